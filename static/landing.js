// Fill in the 3D-view link and a live status line from the API.
async function refresh() {
  try {
    const h = await (await fetch("/api/health")).json();
    if (h.viewer_url) document.getElementById("viewer").href = h.viewer_url;
    const s = await (await fetch("/api/state")).json();
    document.getElementById("status").textContent =
      `t = ${s.time_s.toFixed(2)} s · preset ${s.preset} · S = ${s.stability.toFixed(3)} · ` +
      `error ${s.error_mm.toFixed(3)} mm · snaps ${s.snaps} · log rows ${s.log.rows}`;
  } catch (e) {
    document.getElementById("status").textContent = "server not reachable";
  }
}
refresh();
setInterval(refresh, 1000);
