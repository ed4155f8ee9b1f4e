// ctr-teleop additions to viser's viewer page (served by app/live/view/client_page.py, placed before viser's client so
// these listeners run first).
//
// 1. Number and text fields commit on Enter or when they lose focus, never while typing: keystrokes reach the
//    field but not viser's handlers until then; Escape puts back the value in force.  The field is never clamped
//    here: the server refuses a value out of range and sends the value in force back (app/live/view/client_guard.py).
//    A number field left holding no number (typing "abc" leaves it empty) gets the value in force back.
//    ArrowUp/ArrowDown step a number field by its step as typing would: shown at once, applied on Enter or blur.
// 2. Keyboard teleoperation of the target: ←/→ move it along x, ↑/↓ along y, PageUp/PageDown along z (advance /
//    retract), by STEP_MM per press (Shift ×5, Alt ×0.2); held keys repeat.  These keys never reach the camera.
//    Keys are ignored while a field has focus.  Presses become POST /api/target/nudge requests (one at a time; presses made meanwhile add up).
// 3. A plot shown again after its tab was hidden spans its data again.  viser's plot keeps the x range relative
//    to the data between updates; in a hidden tab the chart is 0 px wide, its range drifts with every update and
//    stays wrong once shown (the Plots tab kept drawing its first second).  Each plot the server sends is its
//    whole window, so the first time a chart is seen wide again its x range is set to the data's.  It reads the
//    charts from viser's `window.__viserTestpoints.uplots`; tests/test_browser.py fails if that moves.
// 4. A file chosen again is uploaded again: a file input whose value is unchanged fires no "change", so after
//    each choice (once viser's own handler has the file) its value is cleared.
// 5. On a software WebGL renderer (SwiftShader, llvmpipe: no GPU, as in a VM or headless chromium) the 3D view is
//    drawn without multisample antialiasing, unless the page's address has `antialias=1`.  Software GL pays for
//    every sample: at 1280×800 a frame of the moving robot took 133 ms with it and 50 ms without (headless
//    chromium, 2 cores), and the pointer's events wait for the frame in progress, so a gizmo drag lagged by a
//    frame.  A hardware renderer is left as viser makes it.  window.__ctrSoftwareGL says which case held.
(() => {
  "use strict";
  const cfg = window.__CTR_TELEOP__ || {};
  const STEP_MM = cfg.step_mm || 1.0;
  // the API on its own port of the host this page came from (same site, so its Origin checks pass)
  const API = cfg.api_port ? `${location.protocol}//${location.hostname}:${cfg.api_port}/` : null;

  // ------------------------------------------------------------------ 1. commit on Enter / blur
  const FIELD = "input.mantine-NumberInput-input, input.mantine-TextInput-input";
  const pending = new WeakMap(); // field → value in force when typing began
  let committing = false;

  const isField = (el) => el instanceof HTMLInputElement && el.matches(FIELD);
  const setNative = (el, v) => {
    const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
    setter.call(el, v);
  };
  const isNumber = (el) => el.matches("input.mantine-NumberInput-input");
  // A number field's step: Mantine's NumberInput holds it in its props (React's fiber on the input), not in the
  // DOM; viser is pinned below 1.2 for such internals, and tests/test_browser.py fails if it moves.
  const stepOf = (el) => {
    const key = Object.keys(el).find((k) => k.startsWith("__reactFiber$"));
    for (let f = key ? el[key] : null, d = 0; f && d < 40; d++, f = f.return) {
      const p = f.memoizedProps;
      if (p && typeof p === "object" && typeof p.step === "number" && p.step > 0) return p.step;
    }
    return null;
  };
  const commit = (el) => {
    if (!pending.has(el)) return;
    const before = pending.get(el);
    pending.delete(el);
    const text = el.value.replace(/,/g, "").trim();
    if (isNumber(el) && (text === "" || !Number.isFinite(Number(text)))) {
      setNative(el, before); // not a number ("abc" leaves the field empty): the value in force is put back
      window.__ctrRestored = (window.__ctrRestored || 0) + 1;
      return;
    }
    committing = true;
    try {
      el.dispatchEvent(new Event("input", { bubbles: true })); // viser now sees the final text, once
    } finally {
      committing = false;
    }
    window.__ctrCommits = (window.__ctrCommits || 0) + 1;
  };

  window.addEventListener(
    "input",
    (e) => {
      const el = e.target;
      if (committing || !isField(el)) return;
      if (!pending.has(el)) pending.set(el, el.defaultValue);
      e.stopImmediatePropagation(); // the field shows the keystroke; viser does not act on it yet
    },
    true,
  );
  window.addEventListener(
    "beforeinput",
    (e) => {
      const el = e.target;
      if (isField(el) && !pending.has(el)) pending.set(el, el.value); // the value before this edit
    },
    true,
  );
  window.addEventListener(
    "keydown",
    (e) => {
      const el = e.target;
      if (!isField(el)) return;
      if (e.key === "Enter") {
        commit(el);
      } else if (e.key === "Escape" && pending.has(el)) {
        setNative(el, pending.get(el));
        pending.delete(el);
        e.stopImmediatePropagation();
      } else if ((e.key === "ArrowUp" || e.key === "ArrowDown") && isNumber(el)) {
        e.stopImmediatePropagation(); // Mantine would step and apply at once: step here, commit as typing does
        e.preventDefault();
        const step = stepOf(el);
        const v = Number(el.value.replace(/,/g, "").trim());
        if (step === null || el.value.trim() === "" || !Number.isFinite(v)) return; // no step, or half-typed
        if (!pending.has(el)) pending.set(el, el.value);
        const next = v + (e.key === "ArrowUp" ? step : -step);
        setNative(el, String(Number(next.toFixed(12)))); // shown, not applied: Enter or leaving commits it
        window.__ctrSteps = (window.__ctrSteps || 0) + 1;
      }
    },
    true,
  );
  const onLeave = (e) => {
    const el = e.target;
    if (!isField(el)) return;
    commit(el);
    e.stopImmediatePropagation(); // viser's blur handler would clamp to the field's range: never silently
  };
  window.addEventListener("focusout", onLeave, true);
  window.addEventListener("blur", onLeave, true);

  // ------------------------------------------------------------------ 2. keyboard teleoperation
  const KEYS = {
    ArrowLeft: [-1, 0, 0],
    ArrowRight: [1, 0, 0],
    ArrowUp: [0, 1, 0],
    ArrowDown: [0, -1, 0],
    PageUp: [0, 0, 1],
    PageDown: [0, 0, -1],
  };
  const typing = (el) =>
    el instanceof HTMLElement && (el.isContentEditable || el.tagName === "INPUT" || el.tagName === "TEXTAREA" || el.tagName === "SELECT");
  // a press anywhere but a field takes the keyboard from the field (the 3D view's controls prevent the
  // browser's own blur, so a field would otherwise keep the arrow keys)
  let pressedOutside = 0; // time of the last press outside any field
  let focusedField = 0; // time a field last took the focus
  const outside = (t) => !typing(t) && !t.closest(".mantine-NumberInput-wrapper, .mantine-Select-dropdown");
  window.addEventListener(
    "pointerdown",
    (e) => {
      const t = e.target instanceof Element ? e.target : null;
      if (!t || !outside(t)) return;
      pressedOutside = performance.now();
      const el = document.activeElement;
      if (el instanceof HTMLElement && typing(el)) el.blur();
    },
    true,
  );
  window.addEventListener(
    "focusin",
    (e) => {
      if (typing(e.target)) focusedField = performance.now();
    },
    true,
  );

  // export links in the Export tab point at the API (its own port of this host)
  window.addEventListener(
    "click",
    (e) => {
      const a = e.target instanceof Element ? e.target.closest("a[data-ctr-api]") : null;
      if (a && API) a.href = API + a.dataset.ctrApi;
    },
    true,
  );

  // presses add up while a request is on its way, so none is lost and a slow server gets one request at a time
  const queued = [0, 0, 0];
  let busy = false;
  const send = () => {
    if (busy || !API || (queued[0] === 0 && queued[1] === 0 && queued[2] === 0)) return;
    const [dx, dy, dz] = queued.map((v) => Math.max(-50, Math.min(50, v)));
    queued[0] -= dx;
    queued[1] -= dy;
    queued[2] -= dz;
    busy = true;
    fetch(API + "api/target/nudge", {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify({ dx_mm: dx, dy_mm: dy, dz_mm: dz }),
      credentials: "include",
    })
      .then((r) => {
        window.__ctrNudges = (window.__ctrNudges || 0) + (r.ok ? 1 : 0);
      })
      .catch(() => {})
      .finally(() => {
        busy = false;
        send();
      });
  };
  window.addEventListener(
    "keydown",
    (e) => {
      const dir = KEYS[e.key];
      if (!dir || e.ctrlKey || e.metaKey) return;
      if (typing(e.target)) {
        if (pressedOutside <= focusedField) return; // the user is in the field: its keys are its own
        e.target.blur(); // pressed elsewhere since: the keys are the target's again
      }
      e.preventDefault();
      e.stopImmediatePropagation(); // these keys belong to the target, not the camera
      const k = STEP_MM * (e.shiftKey ? 5 : 1) * (e.altKey ? 0.2 : 1);
      for (let i = 0; i < 3; i++) queued[i] += dir[i] * k;
      window.__ctrPresses = (window.__ctrPresses || 0) + 1;
      send();
    },
    true,
  );
  window.addEventListener(
    "keyup",
    (e) => {
      if (KEYS[e.key] && !typing(e.target)) e.stopImmediatePropagation();
    },
    true,
  );

  // ------------------------------------------------------------------ 3. plots shown again span their data
  const wasHidden = new Set(); // uuids of the charts seen 0 px wide
  setInterval(() => {
    const charts = (window.__viserTestpoints || {}).uplots || {};
    for (const [uuid, { chart }] of Object.entries(charts)) {
      if (!chart || chart.width === 0) {
        wasHidden.add(uuid);
        continue;
      }
      if (!wasHidden.has(uuid)) continue;
      wasHidden.delete(uuid);
      const x = chart.data && chart.data[0];
      if (x && x.length > 1 && x[x.length - 1] > x[0]) chart.setScale("x", { min: x[0], max: x[x.length - 1] });
      window.__ctrPlotResets = (window.__ctrPlotResets || 0) + 1;
    }
  }, 200);

  // ------------------------------------------------------------------ 5. no antialiasing on software WebGL
  const getContext = HTMLCanvasElement.prototype.getContext;
  const SOFTWARE = /swiftshader|llvmpipe|softpipe|software/i;
  let software = null; // unknown until the first WebGL context is asked for
  const isSoftware = () => {
    if (software === null) {
      software = false;
      try {
        const gl = getContext.call(document.createElement("canvas"), "webgl");
        const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
        software = !!info && SOFTWARE.test(String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)));
        const lose = gl && gl.getExtension("WEBGL_lose_context");
        if (lose) lose.loseContext();
      } catch (err) {
        software = false;
      }
      window.__ctrSoftwareGL = software;
    }
    return software;
  };
  const keepAntialias = new URLSearchParams(location.search).get("antialias") === "1";
  HTMLCanvasElement.prototype.getContext = function (type, attrs) {
    if (!keepAntialias && /webgl/.test(String(type)) && isSoftware()) {
      attrs = Object.assign({}, attrs || {}, { antialias: false });
    }
    return getContext.call(this, type, attrs);
  };

  // ------------------------------------------------------------------ 4. the same file can be chosen again
  window.addEventListener(
    "change",
    (e) => {
      const el = e.target;
      if (el instanceof HTMLInputElement && el.type === "file") setTimeout(() => (el.value = ""), 0);
    },
    true,
  );
})();
