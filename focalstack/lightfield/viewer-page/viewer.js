// focalstack light-field viewer: refocusing by shift-and-add on WebGL2, state in the URL fragment.
// The data come from data.js (window.FOCALSTACK, written by `focalstack view`); nothing is fetched.
"use strict";
(async function () {
  const D = window.FOCALSTACK;
  const cam = D.camera;
  const [NY, NX] = cam.resolution;
  const [NV, NU] = cam.views;
  const GAP = 4;            // image pixels between the panels of the main canvas
  const DIFF_GAIN = 4;      // the difference panel is shown 4 times brighter
  const STEPS = 400;        // depth slider steps, even in 1/z
  const [NEAR, FAR] = cam.working_range;
  const RMAX = Math.max(...cam.u.map((u, i) => Math.hypot(u, cam.v[i])));
  const HALF_U = cam.du * (NU - 1) / 2, HALF_V = cam.du * (NV - 1) / 2;
  const layerOf = new Map(cam.cells.map(([q, p], i) => [q * NU + p, i]));
  const panes = D.truth ? [["reconstruction", 0], ["truth", 1], [`|difference| \u00d7 ${DIFF_GAIN}`, 2]] : [["light field", 0]];
  const SCALE = panes.length > 1 ? 2 : 3;  // screen pixels per image pixel

  const state = { depth: Math.sqrt(NEAR * FAR), u: 0, v: 0, aperture: 1, exposure: 0, panel: "" };
  const $ = (id) => document.getElementById(id);

  // ------------------------------------------------------------------ data
  function bytesOf(text) {
    const bin = atob(text);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  async function inflate(text) {  // zlib-compressed bytes (focalstack.lightfield.viewer._pack)
    const stream = new Blob([bytesOf(text)]).stream().pipeThrough(new DecompressionStream("deflate"));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }
  // x = lo + (b / 255)^2 (hi - lo), the square-root code of focalstack.lightfield.viewer.encode
  async function decode(entry) {
    const lut = new Float32Array(256);
    for (let k = 0; k < 256; k++) lut[k] = entry.lo + (k / 255) ** 2 * (entry.hi - entry.lo);
    const code = await inflate(entry.bytes);
    const out = new Float32Array(code.length);
    for (let i = 0; i < code.length; i++) out[i] = lut[code[i]];
    return out;
  }
  const depthMap = new Float32Array((await inflate(D.depth_map)).buffer);
  const stackPlanes = D.stack ? await decode(D.stack) : null;

  // sRGB OETF (IEC 61966-2-1), the transfer colour.cctf_encoding(..., "sRGB") applies to the PNG previews.
  function srgb(x) {
    x = Math.min(1, Math.max(0, x));
    return x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
  }

  // ------------------------------------------------------------------ optics
  function shearOf(z) {  // b = F_ref / F - 1 with the thin lens F = 1 / (1/f - 1/z)
    const F = 1 / (1 / cam.focal_length - 1 / z);
    return cam.reference_distance / F - 1;
  }
  function depthOfStep(i) { return 1 / (1 / NEAR + (i / STEPS) * (1 / FAR - 1 / NEAR)); }
  function stepOfDepth(z) { return Math.round(STEPS * (1 / z - 1 / NEAR) / (1 / FAR - 1 / NEAR)); }

  // The views to add: (layer, shift x, shift y [px], weight) and the cell's half width h [px].
  // With an open aperture: every open cell within aperture * RMAX of the viewpoint, read at
  // m + b (u_p - u0) / dx and averaged over its cell (the box kernel of focalstack refocus).
  // Closed to a pinhole: the view at the viewpoint, bilinear between grid views (focalstack views --at).
  function taps() {
    const b = shearOf(state.depth), dx = cam.pixel_pitch;
    const chosen = [];
    if (state.aperture > 0) {
      const r = state.aperture * RMAX * (1 + 1e-9);
      cam.u.forEach((u, i) => { if (Math.hypot(u - state.u, cam.v[i] - state.v) <= r) chosen.push(i); });
    }
    if (chosen.length) {
      return { half: Math.abs(b) * cam.du / (2 * dx),
               list: chosen.map((i) => [i, b * (cam.u[i] - state.u) / dx, b * (cam.v[i] - state.v) / dx, 1 / chosen.length]) };
    }
    const axis = (w, n) => {
      const x = Math.min(n - 1, Math.max(0, w / cam.du + (n - 1) / 2));
      const lo = Math.min(Math.floor(x), Math.max(0, n - 2));
      return [[lo, 1 - (x - lo)], [lo + 1, x - lo]].filter(([k, t]) => t > 1e-9 && k < n);
    };
    const list = [];
    for (const [q, wq] of axis(state.v, NV)) for (const [p, wp] of axis(state.u, NU)) {
      const layer = layerOf.get(q * NU + p);
      if (layer !== undefined) list.push([layer, 0, 0, wq * wp]);
    }
    const total = list.reduce((s, t) => s + t[3], 0) || 1;  // closed neighbours: the open ones renormalised
    list.forEach((t) => { t[3] /= total; });
    return { half: 0, list };
  }

  // ------------------------------------------------------------------ WebGL2
  const canvas = $("main");
  canvas.width = panes.length * NX + (panes.length - 1) * GAP;
  canvas.height = NY;
  canvas.style.width = `${canvas.width * SCALE}px`;
  canvas.style.height = `${canvas.height * SCALE}px`;
  const gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false });
  if (!gl) {
    throw new Error("focalstack viewer: WebGL2 is not available");
  }

  // Two passes. 1: per light field, the shift-and-add of bilinear reads A[m] = sum_p w_p L_p(m + c_p)
  // into a float framebuffer with a border of BORDER pixels. 2: every panel convolves A with the
  // cell's box kernel g[n] = mean over |s| <= h of max(0, 1 - |n + s|), which is the same for every
  // cell (focalstack.recon.operators.box_kernel with the centre moved into pass 1), then maps to sRGB.
  const BORDER = Math.ceil(Math.max(...[NEAR, FAR].map((z) => Math.abs(shearOf(z)))) * cam.du / (2 * cam.pixel_pitch)) + 1;
  const MAX_REACH = 16;
  const SUM_W = NX + 2 * BORDER, SUM_H = NY + 2 * BORDER;
  const VERTEX = `#version 300 es
  in vec2 corner;
  void main() { gl_Position = vec4(corner, 0.0, 1.0); }`;
  const SUM = `#version 300 es
  precision highp float;
  precision highp int;
  precision highp sampler2DArray;
  uniform sampler2DArray lf;
  uniform sampler2D taps;
  uniform int ntaps, grey;
  uniform float off, border;
  uniform vec2 size;
  out vec4 colour;
  void main() {
    vec2 px = floor(gl_FragCoord.xy) - border;   // framebuffer row j holds stored row j - border
    vec3 acc = vec3(0.0);
    for (int i = 0; i < ntaps; i++) {
      vec4 tap = texelFetch(taps, ivec2(i, 0), 0);
      vec3 x = texture(lf, vec3((px + off + 0.5 + tap.yz) / size, tap.x)).rgb;
      acc += tap.w * (grey == 1 ? x.rrr : x);
    }
    colour = vec4(acc, 1.0);
  }`;
  const SHOW = `#version 300 es
  precision highp float;
  precision highp int;
  uniform sampler2D sumA, sumB;
  uniform float kernel[${2 * MAX_REACH + 1}];
  uniform int reach, mode, border;
  uniform float gain, diffGain, rows;
  uniform vec2 origin;
  out vec4 colour;
  vec3 box(sampler2D t, ivec2 m) {
    vec3 acc = vec3(0.0);
    for (int a = -reach; a <= reach; a++) for (int c = -reach; c <= reach; c++)
      acc += kernel[a + ${MAX_REACH}] * kernel[c + ${MAX_REACH}] * texelFetch(t, m + ivec2(c, a), 0).rgb;
    return acc;
  }
  vec3 oetf(vec3 x) {
    x = clamp(x, 0.0, 1.0);
    return mix(1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, 12.92 * x, vec3(lessThanEqual(x, vec3(0.0031308))));
  }
  void main() {
    vec2 f = floor(gl_FragCoord.xy - origin);
    ivec2 m = ivec2(int(f.x), int(rows - 1.0 - f.y)) + border;   // stored rows grow downwards
    vec3 value;
    if (mode == 0) value = box(sumA, m);
    else if (mode == 1) value = box(sumB, m);
    else value = diffGain * abs(box(sumA, m) - box(sumB, m));
    colour = vec4(oetf(value * gain), 1.0);
  }`;

  function compile(type, source) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
    return shader;
  }
  function link(fragment, names) {
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl.VERTEX_SHADER, VERTEX));
    gl.attachShader(program, compile(gl.FRAGMENT_SHADER, fragment));
    gl.bindAttribLocation(program, 0, "corner");
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
    const uniforms = {};
    for (const name of names) uniforms[name] = gl.getUniformLocation(program, name);
    return { program, uniforms };
  }
  const sum = link(SUM, ["lf", "taps", "ntaps", "grey", "off", "border", "size"]);
  const show = link(SHOW, ["sumA", "sumB", "kernel", "reach", "mode", "border", "gain", "diffGain", "rows", "origin"]);
  if (!gl.getExtension("EXT_color_buffer_float")) {
    throw new Error("focalstack viewer: EXT_color_buffer_float is not available");
  }

  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0);
  gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);

  function texture2D(unit, filter) {
    gl.activeTexture(gl.TEXTURE0 + unit);
    const t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, filter);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, filter);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return t;
  }

  // One texture array per light field (units 0, 1), its views padded by one zero pixel: with
  // CLAMP_TO_EDGE every read outside the grid is zero, as in the refocus operator.
  function uploadLightField(unit, values, margin) {
    const gy = NY + 2 * margin + 2, gx = NX + 2 * margin + 2, c = D.channels, n = cam.cells.length;
    const padded = new Float32Array(n * gy * gx * c);
    const row = (NX + 2 * margin) * c;
    for (let k = 0; k < n; k++) for (let y = 0; y < gy - 2; y++) {
      const from = (k * (gy - 2) + y) * row, to = ((k * gy + y + 1) * gx + 1) * c;
      padded.set(values.subarray(from, from + row), to);
    }
    gl.activeTexture(gl.TEXTURE0 + unit);
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, gl.createTexture());
    const [internal, format] = c === 1 ? [gl.R16F, gl.RED] : [gl.RGB16F, gl.RGB];
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, internal, gx, gy, n, 0, format, gl.FLOAT, padded);
    for (const [key, value] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
                                [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]])
      gl.texParameteri(gl.TEXTURE_2D_ARRAY, key, value);
    return { unit, size: [gx, gy], off: margin + 1 };
  }
  const fields = [uploadLightField(0, await decode(D.lightfield), D.margin)];
  if (D.truth) fields.push(uploadLightField(1, await decode(D.truth), D.truth.margin));
  const tapTexture = texture2D(2, gl.NEAREST);
  // The sums of pass 1 (units 3, 4), each the colour attachment of its framebuffer.
  const sums = fields.map((_, k) => {
    const t = texture2D(3 + k, gl.NEAREST);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, SUM_W, SUM_H, 0, gl.RGBA, gl.FLOAT, null);
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, t, 0);
    return fb;
  });
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);

  gl.useProgram(sum.program);
  gl.uniform1i(sum.uniforms.taps, 2);
  gl.uniform1i(sum.uniforms.grey, D.channels === 1 ? 1 : 0);
  gl.uniform1f(sum.uniforms.border, BORDER);
  gl.useProgram(show.program);
  gl.uniform1i(show.uniforms.sumA, 3);
  gl.uniform1i(show.uniforms.sumB, D.truth ? 4 : 3);
  gl.uniform1i(show.uniforms.border, BORDER);
  gl.uniform1f(show.uniforms.rows, NY);
  gl.uniform1f(show.uniforms.diffGain, DIFF_GAIN);

  // Mean of max(0, 1 - |t|) over [lo, hi], exactly (trapezoids between its kinks), as operators._triangle_mean.
  function triangleMean(lo, hi) {
    const tri = (t) => Math.max(0, 1 - Math.abs(t));
    if (!(hi > lo)) return tri(lo);
    const pts = [lo, ...[-1, 0, 1].map((k) => Math.min(hi, Math.max(lo, k))), hi];
    let area = 0;
    for (let i = 0; i + 1 < pts.length; i++) area += (pts[i + 1] - pts[i]) * (tri(pts[i]) + tri(pts[i + 1])) / 2;
    return area / (hi - lo);
  }

  function render() {
    const { half, list } = taps();
    const flat = new Float32Array(list.length * 4);
    list.forEach((t, i) => flat.set(t, 4 * i));
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, tapTexture);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, list.length, 1, 0, gl.RGBA, gl.FLOAT, flat);

    gl.useProgram(sum.program);
    gl.uniform1i(sum.uniforms.ntaps, list.length);
    gl.viewport(0, 0, SUM_W, SUM_H);
    fields.forEach((field, k) => {
      gl.bindFramebuffer(gl.FRAMEBUFFER, sums[k]);
      gl.uniform1i(sum.uniforms.lf, field.unit);
      gl.uniform1f(sum.uniforms.off, field.off);
      gl.uniform2f(sum.uniforms.size, ...field.size);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    });
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);

    const reach = Math.min(MAX_REACH, Math.ceil(half) + 1);
    const kernel = new Float32Array(2 * MAX_REACH + 1);
    for (let n = -reach; n <= reach; n++) kernel[n + MAX_REACH] = triangleMean(n - half, n + half);
    gl.useProgram(show.program);
    gl.uniform1fv(show.uniforms.kernel, kernel);
    gl.uniform1i(show.uniforms.reach, reach);
    gl.uniform1f(show.uniforms.gain, Math.pow(2, state.exposure) / D.white);
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.12, 0.12, 0.12, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    panes.forEach(([, mode], k) => {
      gl.viewport(k * (NX + GAP), 0, NX, NY);
      gl.uniform2f(show.uniforms.origin, k * (NX + GAP), 0);
      gl.uniform1i(show.uniforms.mode, mode);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    });
  }

  // ------------------------------------------------------------------ panels (2D canvas)
  function drawCurve() {
    if (!D.score) return;
    const c = $("curve"), g = c.getContext("2d"), W = c.width, H = c.height, pad = 40;
    const re = D.score.re, top = Math.max(...re.map((r) => r.re)) * 1.1 || 1;
    const X = (z) => pad + (W - 2 * pad) * (1 / z - 1 / NEAR) / (1 / FAR - 1 / NEAR);  // even in 1/z
    const Y = (e) => H - pad - (H - 2 * pad) * e / top;
    g.fillStyle = "#111"; g.fillRect(0, 0, W, H);
    g.strokeStyle = "#888"; g.strokeRect(pad, pad, W - 2 * pad, H - 2 * pad);
    g.fillStyle = "#ddd"; g.font = "12px sans-serif";
    g.fillText(`refocusing error (max ${D.score.max_re.toFixed(4)})`, pad, pad - 8);
    for (const z of [NEAR, Math.sqrt(NEAR * FAR), FAR]) g.fillText(`${(z * 1e3).toFixed(0)} mm`, X(z) - 20, H - pad + 16);
    g.fillText(top.toFixed(3), 2, pad + 4); g.fillText("0", pad - 12, H - pad);
    g.strokeStyle = "#6af"; g.beginPath();
    re.forEach((r, i) => (i ? g.lineTo(X(r.depth), Y(r.re)) : g.moveTo(X(r.depth), Y(r.re))));
    g.stroke();
    g.strokeStyle = "#fa4"; g.beginPath(); g.moveTo(X(state.depth), pad); g.lineTo(X(state.depth), H - pad); g.stroke();
  }

  function drawStack() {
    if (!D.stack) return;
    const c = D.channels;
    if (!$("stack").children.length) {
      D.stack.weights.forEach((w, i) => {
        const fig = document.createElement("figure");
        fig.style.display = "inline-block";
        const cv = document.createElement("canvas");
        cv.width = NX; cv.height = NY; cv.style.width = `${NX * 2}px`;
        fig.append(cv, Object.assign(document.createElement("figcaption"), {
          textContent: `plane ${i}: F = ${(D.stack.distances[i] * 1e3).toFixed(3)} mm, S / w (w = ${w.toFixed(3)})` }));
        $("stack").append(fig);
      });
    }
    const gain = Math.pow(2, state.exposure) / D.white;
    $("stack").querySelectorAll("canvas").forEach((cv, i) => {
      const g = cv.getContext("2d"), img = g.createImageData(NX, NY);
      for (let k = 0; k < NX * NY; k++) for (let j = 0; j < 3; j++) {
        const x = stackPlanes[(i * NX * NY + k) * c + (c === 1 ? 0 : j)];
        img.data[4 * k + j] = Math.round(255 * srgb(x * gain));
      }
      for (let k = 0; k < NX * NY; k++) img.data[4 * k + 3] = 255;
      g.putImageData(img, 0, 0);
    });
  }

  // ------------------------------------------------------------------ state <-> URL and controls
  const clampView = () => {
    state.u = Math.min(HALF_U, Math.max(-HALF_U, state.u));
    state.v = Math.min(HALF_V, Math.max(-HALF_V, state.v));
  };
  const short = (x) => String(parseFloat(x.toPrecision(6)));
  function writeHash() {
    const p = new URLSearchParams({ depth: short(state.depth), u: short(state.u), v: short(state.v),
                                    aperture: short(state.aperture), exposure: short(state.exposure) });
    if (state.panel) p.set("panel", state.panel);
    history.replaceState(null, "", "#" + p.toString());
  }
  function readHash() {
    const p = new URLSearchParams(location.hash.slice(1));
    const num = (key, lo, hi) => {
      const x = parseFloat(p.get(key));
      if (p.has(key) && Number.isFinite(x)) state[key] = Math.min(hi, Math.max(lo, x));
    };
    num("depth", NEAR, FAR);
    num("u", -Infinity, Infinity); num("v", -Infinity, Infinity);
    num("aperture", 0, 1); num("exposure", -10, 10);
    if (p.has("panel")) state.panel = p.get("panel");
    clampView();
  }

  let pending = false;
  function update() {  // state changed: URL, controls, labels, then one frame
    writeHash();
    $("depth").value = stepOfDepth(state.depth);
    $("aperture").value = state.aperture;
    $("exposure").value = state.exposure;
    $("depth-value").textContent = `${(state.depth * 1e3).toFixed(1)} mm`;
    $("aperture-value").textContent = state.aperture > 0 ? `${(state.aperture * 100).toFixed(0)} %` : "pinhole";
    $("exposure-value").textContent = `${state.exposure >= 0 ? "+" : ""}${state.exposure.toFixed(1)} EV`;
    $("viewpoint-value").textContent = `u = ${(state.u * 1e3).toFixed(3)} mm, v = ${(state.v * 1e3).toFixed(3)} mm`;
    document.querySelectorAll(".panel").forEach((el) => el.classList.toggle("hidden", el.id !== `panel-${state.panel}`));
    document.querySelectorAll("#panels button").forEach((b) => b.classList.toggle("active", b.dataset.panel === state.panel));
    if (!pending) {
      pending = true;
      requestAnimationFrame(() => {
        pending = false;
        render();
        if (state.panel === "curve") drawCurve();
        if (state.panel === "stack") drawStack();
      });
    }
  }

  $("depth").max = STEPS;
  $("depth").addEventListener("input", (e) => { state.depth = depthOfStep(+e.target.value); update(); });
  $("aperture").addEventListener("input", (e) => { state.aperture = +e.target.value; update(); });
  $("exposure").addEventListener("input", (e) => { state.exposure = +e.target.value; update(); });
  window.addEventListener("hashchange", () => { readHash(); update(); });

  const available = [["curve", "refocusing error", !!D.score], ["stack", "focal stack", !!D.stack], ["camera", "camera and provenance", true]];
  for (const [name, label, shown] of available) {
    if (!shown) continue;
    const b = Object.assign(document.createElement("button"), { textContent: label });
    b.dataset.panel = name;
    b.addEventListener("click", () => { state.panel = state.panel === name ? "" : name; update(); });
    $("panels").append(b);
  }
  $("captions").textContent = panes.map(([name]) => name).join("  |  ");
  $("title").textContent = `focalstack viewer: ${D.source}`;
  $("header").textContent = JSON.stringify({ lightfield: D.source, truth: D.truth ? D.truth.source : null,
                                             stack: D.stack ? D.stack.source : null, ...D.header }, null, 2);

  // Drag: one image width moves the viewpoint across the whole grid. A press without motion focuses there.
  let press = null;
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    press = { x: e.clientX, y: e.clientY, u: state.u, v: state.v, moved: false };
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!press) return;
    const dx = e.clientX - press.x, dy = e.clientY - press.y;
    if (!press.moved && Math.hypot(dx, dy) < 3) return;
    press.moved = true;
    state.u = press.u + dx / (NX * SCALE) * 2 * HALF_U;
    state.v = press.v + dy / (NY * SCALE) * 2 * HALF_V;
    clampView();
    update();
  });
  canvas.addEventListener("pointerup", (e) => {
    if (press && !press.moved) {
      const r = canvas.getBoundingClientRect();
      const x = Math.floor((e.clientX - r.left) / SCALE), y = Math.floor((e.clientY - r.top) / SCALE);
      const col = x % (NX + GAP);
      if (col < NX && y >= 0 && y < NY) {
        state.depth = Math.min(FAR, Math.max(NEAR, depthMap[y * NX + col]));
        update();
      }
    }
    press = null;
  });
  canvas.addEventListener("keydown", (e) => {
    const step = cam.du / 4, moves = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] };
    if (!(e.key in moves)) return;
    e.preventDefault();
    state.u += moves[e.key][0]; state.v += moves[e.key][1];
    clampView();
    update();
  });

  // Frames per second of refocusing: `frames` depth steps across the working range, one per animation frame,
  // each drawn and read back (readPixels waits for the GPU). Also the mean draw time alone.
  function benchmark(frames) {
    return new Promise((resolve) => {
      let i = 0, start = null, busy = 0;
      const pixel = new Uint8Array(4);
      function step() {
        const t = performance.now();
        if (start === null) start = t;
        state.depth = depthOfStep(Math.round((i / Math.max(1, frames - 1)) * STEPS));
        render();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
        busy += performance.now() - t;
        if (++i < frames) { requestAnimationFrame(step); return; }
        const seconds = (performance.now() - start) / 1000;
        update();
        resolve({ fps: frames / seconds, draw_ms: busy / frames, frames });
      }
      requestAnimationFrame(step);
    });
  }

  readHash();
  update();
  window.focalstackViewer = { state, benchmark, ready: true };
})().catch((error) => {
  document.getElementById("error").textContent = `The viewer failed: ${error.message}`;
  console.error(error);
});
