// The notebook view (grainfall.notebook.View, an anywidget): the page's own ray caster, camera
// and picking (render.js, camera.js, pick.js, sent by the Python side with the shaders), over a
// grid that the kernel's messages keep in step: the whole grid first, then the changed layers.

// Each of the page's modules as an ES module from its source (none imports another).
async function loadModules(sources) {
  const loaded = {};
  for (const [name, text] of Object.entries(sources)) {
    if (!name.endsWith(".js")) continue;
    const url = URL.createObjectURL(new Blob([text], { type: "text/javascript" }));
    try {
      loaded[name] = await import(url);
    } finally {
      URL.revokeObjectURL(url);
    }
  }
  return loaded;
}

function element(tag, attributes = {}, parent = null) {
  const node = Object.assign(document.createElement(tag), attributes);
  if (parent) parent.appendChild(node);
  return node;
}

async function render({ model, el }) {
  const sources = model.get("modules");
  const modules = await loadModules(sources);
  const { Camera } = modules["camera.js"];
  const { pick, strokeCentre } = modules["pick.js"];
  const { Renderer } = modules["render.js"];
  const info = model.get("info");
  const dims = info.grid;
  const [nx, ny, nz] = dims;

  const root = element("div", { className: "grainfall-view" }, el);
  const canvas = element("canvas", { tabIndex: 0 }, root);
  const bar = element("div", { className: "grainfall-bar" }, root);
  const label = element("span", { className: "grainfall-step" }, bar);
  let tool = null, material = null, radius = null, timeline = null;
  if (info.mode === "live") {
    tool = element("select", { className: "grainfall-tool", title: "what a click does" }, bar);
    for (const name of ["orbit", "pour", "solid", "erase"]) element("option", { value: name, textContent: name }, tool);
    material = element("select", { className: "grainfall-material", title: "what pour pours" }, bar);
    for (const m of info.materials.slice(2)) element("option", { value: m.id, textContent: m.name }, material);
    radius = element("input", { type: "range", min: 0, max: 6, value: 2, title: "brush radius" }, bar);
  } else {
    timeline = element("input", { type: "range", className: "grainfall-timeline", min: 0,
      max: info.steps.length - 1, value: model.get("frame") }, bar);
    timeline.addEventListener("input", () => { model.set("frame", Number(timeline.value)); model.save_changes(); });
  }

  const renderer = new Renderer(canvas, { vertex: sources["raycast.vert"], fragment: sources["raycast.frag"] });
  const showColouring = () => { renderer.setPalette(info.colourings[model.get("colour_by")].palette); requestDraw(); };
  renderer.setPalette(info.colourings[model.get("colour_by")].palette);
  model.on("change:colour_by", () => showColouring());
  if (Object.keys(info.colourings).length > 1) {
    const colouring = element("select", { className: "grainfall-colour", title: "what the colours show" }, bar);
    for (const by of Object.keys(info.colourings)) element("option", { value: by, textContent: by }, colouring);
    colouring.value = model.get("colour_by");
    colouring.addEventListener("change", () => { model.set("colour_by", colouring.value); model.save_changes(); });
    model.on("change:colour_by", () => { colouring.value = model.get("colour_by"); });
  }
  const camera = new Camera();
  let cells = null, dirty = false, frames = 0, drawn = 0, animation = 0;
  root.dataset.frames = "0";
  root.dataset.drawn = "0";

  const showStep = () => {
    const step = model.get("step");
    label.textContent = info.mode === "live" ? `step ${step}` : `frame ${model.get("frame")} (step ${step})`;
    root.dataset.step = String(step);
    if (timeline) timeline.value = model.get("frame");
  };
  const requestDraw = () => {
    dirty = true;
    if (!animation) animation = requestAnimationFrame(draw);
  };
  function draw() {
    animation = 0;
    if (!dirty || !cells) return;
    dirty = false;
    renderer.draw(camera.frame(dims, canvas));
    root.dataset.drawn = String(++drawn);
  }

  const onMessage = (message, buffers) => {
    if (message.type !== "frame") return;
    const view = buffers[0];
    const data = new Uint8Array(view.buffer, view.byteOffset, view.byteLength);
    if (message.runs === null) {
      cells = new Uint8Array(data);
    } else {
      let at = 0;
      for (const [lo, hi] of message.runs) {
        const size = (hi - lo) * nx * ny;
        cells.set(data.subarray(at, at + size), lo * nx * ny);
        at += size;
      }
    }
    renderer.setCells(cells, dims, message.runs);
    root.dataset.frames = String(++frames);
    root.dataset.step = String(message.step);
    requestDraw();
  };
  model.on("msg:custom", onMessage);
  model.on("change:step", showStep);
  model.on("change:frame", showStep);

  let dragging = null;
  canvas.addEventListener("pointerdown", (event) => {
    const painting = tool && tool.value !== "orbit";
    if (painting && cells) {
      const hit = pick(camera.frame(dims, canvas), canvas.getBoundingClientRect(), cells, dims,
        event.clientX, event.clientY);
      const centre = strokeCentre(hit, tool.value, dims);
      if (centre) {
        model.send({ type: "paint", cell: centre, radius: Number(radius.value), tool: tool.value,
          material: Number(material.value) });
      }
      return;
    }
    dragging = { x: event.clientX, y: event.clientY };
    canvas.setPointerCapture(event.pointerId);
  });
  canvas.addEventListener("pointermove", (event) => {
    if (!dragging) return;
    camera.orbit(event.clientX - dragging.x, event.clientY - dragging.y);
    dragging = { x: event.clientX, y: event.clientY };
    requestDraw();
  });
  canvas.addEventListener("pointerup", () => { dragging = null; });
  canvas.addEventListener("wheel", (event) => {
    event.preventDefault();
    camera.zoom(event.deltaY);
    requestDraw();
  }, { passive: false });
  const resized = new ResizeObserver(requestDraw);
  resized.observe(canvas);

  showStep();
  model.send({ type: "ready" }); // the kernel answers with the whole grid
  return () => {
    resized.disconnect();
    if (animation) cancelAnimationFrame(animation);
    model.off("msg:custom", onMessage);
    model.off("change:step", showStep);
    model.off("change:frame", showStep);
  };
}

export default { render };
