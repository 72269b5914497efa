// The page's buttons, keys and pointer: they act on the current source (main.js), whatever
// its mode.

const $ = (id) => document.getElementById(id);
const PAINT_REPEAT_MS = 200; // the same cell is painted again only after this long
const PAINT_GAP_MS = 30; // strokes stay well under the server's message rate

export function wireControls({ state, canvas, strokeAt, nextFrame, requestDraw, draw }) {
  const source = () => state.source;
  const playback = () => state.info && state.info.mode === "playback";

  function togglePlay() {
    if (playback()) {
      state.playing = !state.playing;
      if (state.playing && state.frameIndex >= state.info.frames - 1) source().seek(0);
      else if (state.playing) nextFrame();
      $("play").textContent = state.playing ? "Pause" : "Play";
      return;
    }
    if (state.paused) state.play(); else state.pause();
    $("play").textContent = state.paused ? "Play" : "Pause";
  }

  function selectTool(tool) {
    state.tool = tool;
    for (const b of document.querySelectorAll("[data-tool]")) b.classList.toggle("active", b.dataset.tool === tool);
    canvas.classList.toggle("painting", tool !== "orbit");
  }

  function selectMaterial(id) {
    if (!state.info || id <= 0 || id >= state.info.materials.length) return;
    state.material = id;
    for (const b of document.querySelectorAll(".swatch")) b.classList.toggle("active", Number(b.dataset.material) === id);
    if (state.tool === "orbit" || state.tool === "erase") selectTool("pour");
  }

  function setBrush(size) {
    state.brush = Math.max(0, Math.min(Number($("brush").max), size));
    $("brush").value = state.brush;
    $("brush-label").textContent = state.brush;
  }

  function screenshot() {
    draw();
    const link = document.createElement("a");
    link.download = `grainfall-step-${state.step}.png`;
    link.href = canvas.toDataURL("image/png");
    link.click();
  }

  let lastPaint = { key: "", time: 0 };
  function paintAt(event) {
    const stroke = strokeAt(event);
    if (!stroke) return;
    const key = [stroke.x, stroke.y, stroke.z].join(",");
    const now = performance.now();
    if (key === lastPaint.key && now - lastPaint.time < PAINT_REPEAT_MS) return;
    if (now - lastPaint.time < PAINT_GAP_MS) return;
    lastPaint = { key, time: now };
    source().paint(stroke);
  }

  function seekBy(delta) {
    const frame = Math.max(0, Math.min(state.info.frames - 1, state.frameIndex + delta));
    source().seek(frame);
  }

  $("play").addEventListener("click", togglePlay);
  $("step").addEventListener("click", () => source().step(1));
  $("reset").addEventListener("click", () => source().reset());
  $("shot").addEventListener("click", screenshot);
  $("save").addEventListener("click", () => source().save());
  $("speed").addEventListener("change", (e) => source().speed(e.target.value ? Number(e.target.value) : null));
  $("colour-by").addEventListener("change", (e) => state.setColouring(e.target.value));
  $("frame").addEventListener("input", (e) => source().seek(Number(e.target.value)));
  $("brush").addEventListener("input", (e) => setBrush(Number(e.target.value)));
  for (const b of document.querySelectorAll("[data-tool]")) b.addEventListener("click", () => selectTool(b.dataset.tool));

  let drag = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.focus();
    canvas.setPointerCapture(e.pointerId);
    const painting = state.tool !== "orbit" && e.button === 0 && !e.shiftKey && state.info && state.info.mode === "live";
    drag = { x: e.clientX, y: e.clientY, mode: e.shiftKey ? "pan" : painting ? "paint" : "orbit" };
    if (painting) paintAt(e);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.mode === "paint") { paintAt(e); return; }
    if (drag.mode === "orbit") state.camera.orbit(dx, dy);
    else state.camera.pan(dx, dy, state.dims, canvas);
    requestDraw();
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    state.camera.zoom(e.deltaY);
    requestDraw();
  }, { passive: false });

  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    const k = e.key;
    if (k === " ") { e.preventDefault(); togglePlay(); }
    else if (k === "n" || k === "N") source().step(1);
    else if (k === "r" || k === "R") source().reset();
    else if (k === "c" || k === "C") screenshot();
    else if ((k === "s" || k === "S") && !$("save").hidden) source().save();
    else if (k === "o" || k === "O") selectTool("orbit");
    else if (k === "p" || k === "P") selectTool("pour");
    else if (k === "e" || k === "E") selectTool("erase");
    else if (k === "w" || k === "W") selectTool("solid");
    else if (k === "[") setBrush(state.brush - 1);
    else if (k === "]") setBrush(state.brush + 1);
    else if (k >= "1" && k <= "8") selectMaterial(Number(k));
    else if ((k === "ArrowRight" || k === "ArrowLeft") && playback()) seekBy(k === "ArrowRight" ? 1 : -1);
  });
  window.addEventListener("resize", requestDraw);
  setBrush(2);
  return { selectMaterial };
}
