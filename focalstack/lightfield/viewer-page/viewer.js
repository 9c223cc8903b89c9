// focalstack light-field viewer: refocusing by shift-and-add on WebGL2 (or on the CPU in a 2D canvas),
// state in the URL fragment. The data come from data.js (window.FOCALSTACK, written by `focalstack view`);
// nothing is fetched.
"use strict";
(async function () {
  const D = window.FOCALSTACK;
  const cam = D.camera;
  const [NY, NX] = cam.resolution;
  const [NV, NU] = cam.views;
  const GAP = 4;            // image pixels between the panes of the main canvas
  const DIFF_GAIN = 4;      // the difference pane is shown 4 times brighter
  const STEPS = 400;        // depth slider steps, even in 1/z
  const TRUTH_LIMITED = 4;  // an RE within 4x of the truth's own floor is limited by the truth (README)
  const [NEAR, FAR] = cam.working_range;
  const RMAX = Math.max(...cam.u.map((u, i) => Math.hypot(u, cam.v[i])));
  const HALF_U = cam.du * (NU - 1) / 2, HALF_V = cam.du * (NV - 1) / 2;
  const layerOf = new Map(cam.cells.map(([q, p], i) => [q * NU + p, i]));
  const panes = D.truth ? [["reconstruction", 0], ["truth", 1], [`|difference| \u00d7 ${DIFF_GAIN}`, 2]] : [["light field", 0]];
  const SCALE = panes.length > 1 ? 2 : 3;  // screen pixels per image pixel at zoom 1
  const ZOOM_MAX = 16;

  const state = { depth: D.start_depth, u: 0, v: 0, aperture: 1, exposure: 0, panel: "", lf: 0, zoom: 1,
                  overlay: 0, epi: null, renderer: "" };
  const $ = (id) => document.getElementById(id);
  const mm = (z) => `${(z * 1e3).toFixed(1)} mm`;
  const fileName = (path) => path.split(/[\\/]/).pop();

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
  const floats = async (text) => new Float32Array((await inflate(text)).buffer);
  // Every light field the page shows: its views (n_open, gy, gx[, c]) and margin; the reconstructions
  // also their depth map and its confidence (field of view, row-major).
  const fields = [];
  for (const entry of D.lightfields) {
    fields.push({ entry, margin: entry.margin, values: await decode(entry),
                  depth: await floats(entry.depth_map), confidence: await floats(entry.confidence) });
  }
  const truth = D.truth ? { entry: D.truth, margin: D.truth.margin, values: await decode(D.truth) } : null;
  const stackPlanes = D.stack ? await decode(D.stack) : null;
  const current = () => fields[state.lf];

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

  // Mean of max(0, 1 - |t|) over [lo, hi], exactly (trapezoids between its kinks), as operators._triangle_mean.
  function triangleMean(lo, hi) {
    const tri = (t) => Math.max(0, 1 - Math.abs(t));
    if (!(hi > lo)) return tri(lo);
    const pts = [lo, ...[-1, 0, 1].map((k) => Math.min(hi, Math.max(lo, k))), hi];
    let area = 0;
    for (let i = 0; i + 1 < pts.length; i++) area += (pts[i + 1] - pts[i]) * (tri(pts[i]) + tri(pts[i + 1])) / 2;
    return area / (hi - lo);
  }

  // A frame: the taps, the cell's box kernel g[n] = mean over |s| <= h of max(0, 1 - |n + s|) (the same
  // for every cell: focalstack.recon.operators.box_kernel with the centre moved into the taps), the gain.
  const MAX_REACH = 16;
  function plan() {
    const { half, list } = taps();
    const reach = Math.min(MAX_REACH, Math.ceil(half) + 1);
    const kernel = new Float32Array(2 * MAX_REACH + 1);
    for (let n = -reach; n <= reach; n++) kernel[n + MAX_REACH] = triangleMean(n - half, n + half);
    return { list, reach, kernel, gain: Math.pow(2, state.exposure) / D.white };
  }
  // Pixels outside the field of view that the shifts reach, at the far ends of the working range.
  const BORDER = Math.ceil(Math.max(...[NEAR, FAR].map((z) => Math.abs(shearOf(z)))) * cam.du / (2 * cam.pixel_pitch)) + 1;
  const SUM_W = NX + 2 * BORDER, SUM_H = NY + 2 * BORDER;

  // ------------------------------------------------------------------ WebGL2 renderer
  // Four passes per frame. 1: the shift-and-add of bilinear reads A[m] = sum_p w_p L_p(m + c_p) into a float
  // framebuffer with a border of BORDER pixels; 2, 3: the box kernel, separable, along x then y; 4: every pane
  // (A, the truth's B, or DIFF_GAIN |A - B|) mapped to sRGB. Framebuffer rows hold stored rows (downwards);
  // only pass 4 flips them onto the screen. Grey light fields travel in pairs, the shown one in the red and
  // the truth in the green channel of one texture array, so that one read serves both (the shift-and-add
  // is most of the work); colour light fields take one texture array and one pass 1 each.
  function webglRenderer(canvas) {
    const gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false });
    if (!gl) throw new Error("WebGL2 is not available");
    if (!gl.getExtension("EXT_color_buffer_float")) throw new Error("EXT_color_buffer_float is not available");
    const GREY = D.channels === 1;
    const VERTEX = `#version 300 es
    in vec2 corner;
    void main() { gl_Position = vec4(corner, 0.0, 1.0); }`;
    const HEAD = `#version 300 es
    precision highp float;
    precision highp int;
    precision highp sampler2DArray;
    out vec4 colour;
    `;
    const [ACC, READ] = GREY ? ["vec2", "rg"] : ["vec3", "rgb"];
    // The taps are uniforms (faster to read than a texture); a grid with more open views than the
    // fragment uniforms hold is drawn by the CPU fallback instead.
    const TAPS = cam.cells.length, spare = gl.getParameter(gl.MAX_FRAGMENT_UNIFORM_VECTORS) - 16;
    if (TAPS > spare) throw new Error(`${TAPS} open views are more than this WebGL's ${spare} spare fragment uniforms`);
    const SUM = HEAD + `
    uniform sampler2DArray lf;
    uniform vec4 taps[${TAPS}];
    uniform int ntaps;
    uniform float border;
    uniform vec2 size;
    void main() {
      vec2 px = floor(gl_FragCoord.xy) - border;   // framebuffer row j holds stored row j - border
      vec2 base = (px + float(MARGIN + 1) + 0.5) / size, inv = 1.0 / size;
      ${ACC} acc = ${ACC}(0.0);
      for (int i = 0; i < ntaps; i++) {
        vec4 tap = taps[i];
        acc += tap.w * texture(lf, vec3(base + tap.yz * inv, tap.x)).${READ};
      }
      colour = vec4(acc, ${GREY ? "0.0, " : ""}1.0);
    }`;
    const BOX = HEAD + `
    uniform sampler2D source;
    uniform float kernel[${2 * MAX_REACH + 1}];
    uniform int reach;
    uniform ivec2 step, offset;   // (1, 0): along x, (0, 1): along y; where output pixel 0 reads
    void main() {
      ivec2 m = ivec2(floor(gl_FragCoord.xy)) + offset;
      vec4 acc = vec4(0.0);
      for (int a = -reach; a <= reach; a++) acc += kernel[a + ${MAX_REACH}] * texelFetch(source, m + a * step, 0);
      colour = acc;
    }`;
    const SHOW = HEAD + `
    uniform sampler2D boxA, boxB;
    uniform int mode;
    uniform float gain, diffGain, rows;
    uniform vec2 origin;
    vec3 oetf(vec3 x) {
      x = clamp(x, 0.0, 1.0);
      return mix(1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, 12.92 * x, vec3(lessThanEqual(x, vec3(0.0031308))));
    }
    void main() {
      vec2 f = floor(gl_FragCoord.xy - origin);
      ivec2 m = ivec2(int(f.x), int(rows - 1.0 - f.y));   // stored rows grow downwards
      vec4 s = texelFetch(boxA, m, 0);
      ${GREY ? "vec3 a = s.rrr, b = s.ggg;" : "vec3 a = s.rgb, b = texelFetch(boxB, m, 0).rgb;"}
      vec3 value = mode == 0 ? a : (mode == 1 ? b : diffGain * abs(a - b));
      colour = vec4(oetf(value * gain), 1.0);
    }`;
    // Every light field is stored with the largest margin of them all (zeros around a smaller one, which
    // is what a read outside its grid gives anyway), plus one zero pixel: with CLAMP_TO_EDGE every read
    // outside the grid is zero, as in the refocus operator.
    const MARGIN = Math.max(...fields.map((f) => f.margin), truth ? truth.margin : 0);
    const GY = NY + 2 * MARGIN + 2, GX = NX + 2 * MARGIN + 2, N = cam.cells.length;
    function compile(type, source) {
      const shader = gl.createShader(type);
      gl.shaderSource(shader, source.replace("MARGIN", String(MARGIN)));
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
    const sum = link(SUM, ["lf", "taps", "ntaps", "border", "size"]);
    const box = link(BOX, ["source", "kernel", "reach", "step", "offset"]);
    const show = link(SHOW, ["boxA", "boxB", "mode", "gain", "diffGain", "rows", "origin"]);

    gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);

    // Texture units: 0 the light-field array, 3 and 4 the panes' sources, 5 a pass's source,
    // 7 for uploads.
    function target(width, height) {
      gl.activeTexture(gl.TEXTURE7);
      const texture = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, texture);
      for (const key of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, key, gl.NEAREST);
      for (const key of [gl.TEXTURE_WRAP_S, gl.TEXTURE_WRAP_T]) gl.texParameteri(gl.TEXTURE_2D, key, gl.CLAMP_TO_EDGE);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, width, height, 0, gl.RGBA, gl.FLOAT, null);
      const framebuffer = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, texture, 0);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      return { texture, framebuffer, width, height };
    }
    // The views of `parts` (one light field, or a grey pair), interleaved channel after channel.
    const wide = !!gl.getExtension("OES_texture_float_linear");  // 32-bit floats filtered: no conversion per read
    function upload(parts) {
      const c = D.channels, depth = parts.length * c, values = new Float32Array(N * GY * GX * depth);
      parts.forEach((field, j) => {
        const shift = MARGIN - field.margin + 1, gy = NY + 2 * field.margin, gx = NX + 2 * field.margin;
        for (let k = 0; k < N; k++) for (let y = 0; y < gy; y++) for (let x = 0; x < gx; x++) for (let ch = 0; ch < c; ch++)
          values[((k * GY + y + shift) * GX + x + shift) * depth + j * c + ch] = field.values[((k * gy + y) * gx + x) * c + ch];
      });
      const formats = { 1: [wide ? gl.R32F : gl.R16F, gl.RED], 2: [wide ? gl.RG32F : gl.RG16F, gl.RG],
                        3: [wide ? gl.RGB32F : gl.RGB16F, gl.RGB] }[depth];
      const texture = gl.createTexture();
      gl.activeTexture(gl.TEXTURE7);
      gl.bindTexture(gl.TEXTURE_2D_ARRAY, texture);
      gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
      gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, formats[0], GX, GY, N, 0, formats[1], gl.FLOAT, values);
      for (const [key, value] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
                                  [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]])
        gl.texParameteri(gl.TEXTURE_2D_ARRAY, key, value);
      return texture;
    }
    // The arrays pass 1 reads for light field k: [shown + truth] when grey, else [shown] and [truth];
    // each uploaded once, when first shown.
    const uploads = new Map();
    function arrayOf(parts) {
      const key = parts.map((f) => (f === truth ? "truth" : fields.indexOf(f))).join("+");
      if (!uploads.has(key)) uploads.set(key, upload(parts));
      return uploads.get(key);
    }
    const withTruth = (k) => [fields[k], ...(truth ? [truth] : [])];
    const arraysOf = (k) => (GREY ? [arrayOf(withTruth(k))] : withTruth(k).map((f) => arrayOf([f])));
    const sums = [0, 1].map(() => target(SUM_W, SUM_H));
    const rows = [0, 1].map(() => target(NX, SUM_H));
    const boxes = [0, 1].map(() => target(NX, NY));

    gl.useProgram(sum.program);
    gl.uniform1i(sum.uniforms.lf, 0);
    gl.uniform1f(sum.uniforms.border, BORDER);
    gl.uniform2f(sum.uniforms.size, GX, GY);
    gl.useProgram(box.program);
    gl.uniform1i(box.uniforms.source, 5);
    gl.useProgram(show.program);
    gl.uniform1i(show.uniforms.boxA, 3);
    gl.uniform1i(show.uniforms.boxB, 4);
    gl.uniform1f(show.uniforms.rows, NY);
    gl.uniform1f(show.uniforms.diffGain, DIFF_GAIN);

    function bindTexture(unit, texture, kind = gl.TEXTURE_2D) {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(kind, texture);
    }
    // Draw into `output`, only where the later passes read: `inset` pixels in from every edge of the border.
    function pass(program, output, bind, inset) {
      gl.useProgram(program);
      bind();
      gl.bindFramebuffer(gl.FRAMEBUFFER, output.framebuffer);
      gl.viewport(inset[0], inset[1], output.width - 2 * inset[0], output.height - 2 * inset[1]);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
    function draw(frame) {
      const flat = new Float32Array(frame.list.length * 4);
      frame.list.forEach((t, i) => flat.set(t, 4 * i));
      const inside = BORDER - frame.reach;
      arraysOf(state.lf).forEach((array, k) => {
        pass(sum.program, sums[k], () => {
          bindTexture(0, array, gl.TEXTURE_2D_ARRAY);
          gl.uniform1i(sum.uniforms.ntaps, frame.list.length);
          gl.uniform4fv(sum.uniforms.taps, flat);
        }, [inside, inside]);
        for (const [source, output, step, offset, inset] of [[sums[k], rows[k], [1, 0], [BORDER, 0], [0, inside]],
                                                             [rows[k], boxes[k], [0, 1], [0, BORDER], [0, 0]]]) {
          pass(box.program, output, () => {
            bindTexture(5, source.texture);
            gl.uniform1fv(box.uniforms.kernel, frame.kernel);
            gl.uniform1i(box.uniforms.reach, frame.reach);
            gl.uniform2i(box.uniforms.step, ...step);
            gl.uniform2i(box.uniforms.offset, ...offset);
          }, inset);
        }
      });
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.useProgram(show.program);
      bindTexture(3, boxes[0].texture);
      bindTexture(4, boxes[1].texture);
      gl.uniform1f(show.uniforms.gain, frame.gain);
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
    const pixel = new Uint8Array(4);
    return { name: "WebGL2", draw, finish: () => gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel) };
  }

  // ------------------------------------------------------------------ CPU renderer (2D canvas)
  // The same four passes in JavaScript, for a browser without WebGL2 or after the GPU context was lost.
  function cpuRenderer(canvas) {
    const g = canvas.getContext("2d");
    const C = D.channels, OUT = C === 1 ? 1 : 3;
    const sumBuffers = [0, 1].map(() => new Float32Array(SUM_W * SUM_H * OUT));
    const rowBuffers = [0, 1].map(() => new Float32Array(NX * SUM_H * OUT));
    const boxBuffers = [0, 1].map(() => new Float32Array(NX * NY * OUT));
    // Bilinear read with zeros outside the stored grid, as the padded texture with CLAMP_TO_EDGE.
    // Only the pixels the box kernel reads: `inside` pixels in from each edge of the border.
    function shiftAndAdd(field, list, out, inside) {
      out.fill(0);
      const gy = NY + 2 * field.margin, gx = NX + 2 * field.margin, values = field.values, plane = gy * gx;
      const read = (base, yy, xx, c) => (yy < 0 || yy >= gy || xx < 0 || xx >= gx ? 0 : values[(base + yy * gx + xx) * C + c]);
      for (const [layer, sx, sy, w] of list) {
        const base = layer * plane;
        for (let j = inside; j < SUM_H - inside; j++) {
          const y = j - BORDER + field.margin + sy, y0 = Math.floor(y), fy = y - y0;
          for (let i = inside; i < SUM_W - inside; i++) {
            const x = i - BORDER + field.margin + sx, x0 = Math.floor(x), fx = x - x0;
            for (let c = 0; c < OUT; c++) {
              out[(j * SUM_W + i) * OUT + c] += w * ((1 - fy) * ((1 - fx) * read(base, y0, x0, c) + fx * read(base, y0, x0 + 1, c))
                                                     + fy * ((1 - fx) * read(base, y0 + 1, x0, c) + fx * read(base, y0 + 1, x0 + 1, c)));
            }
          }
        }
      }
    }
    function convolve(input, width, output, outWidth, outHeight, step, offset, frame, rows = [0, outHeight]) {
      for (let j = rows[0]; j < rows[1]; j++) for (let i = 0; i < outWidth; i++) for (let c = 0; c < OUT; c++) {
        let acc = 0;
        for (let a = -frame.reach; a <= frame.reach; a++) {
          const x = i + offset[0] + a * step[0], y = j + offset[1] + a * step[1];
          acc += frame.kernel[a + MAX_REACH] * input[(y * width + x) * OUT + c];
        }
        output[(j * outWidth + i) * OUT + c] = acc;
      }
    }
    function draw(frame) {
      const shown = truth ? [current(), truth] : [current()];
      shown.forEach((field, k) => {
        const inside = BORDER - frame.reach;
        shiftAndAdd(field, frame.list, sumBuffers[k], inside);
        convolve(sumBuffers[k], SUM_W, rowBuffers[k], NX, SUM_H, [1, 0], [BORDER, 0], frame, [inside, SUM_H - inside]);
        convolve(rowBuffers[k], NX, boxBuffers[k], NX, NY, [0, 1], [0, BORDER], frame);
      });
      g.fillStyle = "rgb(31, 31, 31)";
      g.fillRect(0, 0, canvas.width, canvas.height);
      const image = g.createImageData(NX, NY);
      const [a, b] = [boxBuffers[0], boxBuffers[truth ? 1 : 0]];
      panes.forEach(([, mode], k) => {
        for (let m = 0; m < NX * NY; m++) {
          for (let c = 0; c < 3; c++) {
            const j = m * OUT + (OUT === 1 ? 0 : c);
            const value = mode === 0 ? a[j] : (mode === 1 ? b[j] : DIFF_GAIN * Math.abs(a[j] - b[j]));
            image.data[4 * m + c] = Math.round(255 * srgb(value * frame.gain));
          }
          image.data[4 * m + 3] = 255;
        }
        g.putImageData(image, k * (NX + GAP), 0);
      });
    }
    return { name: "2D canvas (CPU)", draw, finish: () => {} };
  }

  // ------------------------------------------------------------------ the main canvas and its renderer
  let canvas = $("main");
  const overlay = $("overlay-canvas");
  function sizeCanvases() {
    for (const c of [canvas, overlay]) {
      c.width = panes.length * NX + (panes.length - 1) * GAP;
      c.height = NY;
    }
  }
  sizeCanvases();
  let renderer;
  const notice = (text) => { $("notice").textContent = text; };
  // A fresh canvas in place of the old one (a canvas keeps the kind of context it first gave).
  function fallBack(reason) {
    const fresh = document.createElement("canvas");
    for (const name of ["id", "class", "tabindex"]) if (canvas.hasAttribute(name)) fresh.setAttribute(name, canvas.getAttribute(name));
    canvas.replaceWith(fresh);
    canvas = fresh;
    sizeCanvases();
    renderer = cpuRenderer(canvas);
    notice(`${reason}: drawing on the CPU in a 2D canvas instead (slower; same pictures).`);
    layout();
  }
  function startRenderer() {
    if (state.renderer === "2d") { renderer = cpuRenderer(canvas); return; }
    try {
      renderer = webglRenderer(canvas);
      canvas.addEventListener("webglcontextlost", () => { fallBack("The WebGL context was lost"); update(); });
    } catch (error) {
      fallBack(`WebGL2 cannot draw here (${error.message})`);
    }
  }

  // ------------------------------------------------------------------ overlay: depth map and the EPI line
  // viridis, 9 stops (matplotlib): near objects bright, far dark.
  const VIRIDIS = [[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
                   [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]];
  function viridis(t) {
    const x = Math.min(1, Math.max(0, t)) * (VIRIDIS.length - 1), k = Math.min(VIRIDIS.length - 2, Math.floor(x)), f = x - k;
    return VIRIDIS[k].map((a, j) => a + f * (VIRIDIS[k + 1][j] - a));
  }
  const nearness = (z) => (1 / z - 1 / FAR) / (1 / NEAR - 1 / FAR);
  function drawOverlay() {
    const g = overlay.getContext("2d");
    g.clearRect(0, 0, overlay.width, overlay.height);
    if (state.overlay) {
      const field = current(), image = g.createImageData(NX, NY);
      for (let y = 0; y < NY; y++) for (let x = 0; x < NX; x++) {
        const m = y * NX + x, low = field.confidence[m] < D.low_confidence;
        const [r, gr, b] = low ? [128, 128, 128] : viridis(nearness(field.depth[m]));
        image.data.set([r, gr, b, low ? ((x + y) % 4 < 2 ? 200 : 0) : 170], 4 * m);  // hatched where low
      }
      g.putImageData(image, 0, 0);
    }
    if (state.panel === "epi") {
      const [x0, y0, x1, y1] = state.epi || defaultLine();
      g.strokeStyle = "#f4a"; g.lineWidth = 1;
      panes.forEach((_, k) => {
        g.beginPath(); g.moveTo(k * (NX + GAP) + x0 + 0.5, y0 + 0.5); g.lineTo(k * (NX + GAP) + x1 + 0.5, y1 + 0.5); g.stroke();
      });
    }
  }
  function drawLegend() {
    $("legend").classList.toggle("hidden", !state.overlay);
    if (!state.overlay) return;
    const c = $("legend-bar"), g = c.getContext("2d");
    for (let i = 0; i < c.width; i++) { g.fillStyle = `rgb(${viridis(1 - i / (c.width - 1)).join(",")})`; g.fillRect(i, 0, 1, c.height); }
    $("legend-near").textContent = `near ${mm(NEAR)}`;
    $("legend-far").textContent = `${mm(FAR)} far (even in 1/z)`;
    $("legend-note").textContent = `grey hatching: depth confidence below ${D.low_confidence} (no texture to match); ` +
      `depth of ${current().entry.source}`;
  }

  // ------------------------------------------------------------------ layout and zoom
  function layout() {
    const w = canvas.width * SCALE * state.zoom, h = canvas.height * SCALE * state.zoom;
    for (const c of [canvas, overlay]) { c.style.width = `${w}px`; c.style.height = `${h}px`; }
    $("stage").style.width = `${w}px`;
    $("zoom-value").textContent = `${state.zoom.toFixed(state.zoom < 10 ? 2 : 1)}\u00d7`;
  }
  // Zoom by `factor` keeping the image point under (clientX, clientY) where it is (the viewport's centre by default).
  function zoomBy(factor, clientX, clientY) {
    const port = $("viewport"), r = port.getBoundingClientRect();
    const cx = (clientX ?? r.left + port.clientWidth / 2) - r.left, cy = (clientY ?? r.top + port.clientHeight / 2) - r.top;
    const before = state.zoom;
    state.zoom = Math.min(ZOOM_MAX, Math.max(1, state.zoom * factor));
    const k = state.zoom / before;
    layout();
    port.scrollLeft = (port.scrollLeft + cx) * k - cx;
    port.scrollTop = (port.scrollTop + cy) * k - cy;
    update();
  }

  // ------------------------------------------------------------------ readouts and panels (2D canvas)
  // RE of the current light field at depth z: linear in 1/z between the scored depths.
  function reAt(re, z) {
    const t = 1 / z;
    for (let i = 0; i + 1 < re.length; i++) {
      const [a, b] = [1 / re[i].depth, 1 / re[i + 1].depth];
      if ((t - a) * (t - b) <= 0) return re[i].re + (re[i + 1].re - re[i].re) * (a === b ? 0 : (t - a) / (b - a));
    }
    return re[Math.abs(1 / re[0].depth - t) < Math.abs(1 / re[re.length - 1].depth - t) ? 0 : re.length - 1].re;
  }
  const floor = D.truth ? D.truth.floor : null;
  const limited = (re) => floor !== null && re < TRUTH_LIMITED * floor;
  function readouts() {
    const score = current().entry.score;
    if (!score) { $("re-value").textContent = ""; return; }
    const here = reAt(score.re, state.depth);
    $("re-value").textContent = `refocusing error at ${mm(state.depth)}: ${here.toFixed(4)} (max ${score.max_re.toFixed(4)}` +
      (floor !== null ? `; the truth's own floor ${floor.toFixed(4)}` : "") + ")" +
      (limited(here) ? `: within ${TRUTH_LIMITED}x of the floor, limited by the truth` : "");
  }
  function niceTicks(lo, hi, count) {
    const step0 = (hi - lo) / count, mag = Math.pow(10, Math.floor(Math.log10(step0)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0);
    const ticks = [];
    for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-12; t += step) ticks.push(t);
    return ticks;
  }
  const CURVE_COLOURS = ["#6af", "#fa4", "#6d6", "#e6e", "#ee6", "#6ee", "#f66", "#aaa", "#fff"];
  function drawCurve() {
    const scored = fields.filter((f) => f.entry.score);
    if (!scored.length) return;
    const c = $("curve"), g = c.getContext("2d"), W = c.width, H = c.height;
    const left = 48, right = 16, top = 12, bottom = 24;
    const highest = Math.max(...scored.flatMap((f) => f.entry.score.re.map((r) => r.re)), floor ?? 0);
    const ymax = highest * 1.1 || 1;
    const X = (z) => left + (W - left - right) * (1 / z - 1 / NEAR) / (1 / FAR - 1 / NEAR);  // even in 1/z
    const Y = (e) => H - bottom - (H - top - bottom) * e / ymax;
    g.fillStyle = "#111"; g.fillRect(0, 0, W, H);
    g.strokeStyle = "#888"; g.strokeRect(left, top, W - left - right, H - top - bottom);
    g.fillStyle = "#ddd"; g.font = "12px sans-serif"; g.textAlign = "center";
    // Depth ticks at round distances, placed even in 1/z.
    const ticks = niceTicks(1 / FAR, 1 / NEAR, 6).map((t) => 1 / t).filter((z) => z >= NEAR && z <= FAR && Number.isFinite(z));
    for (const z of ticks) {
      g.fillText((z * 1e3).toFixed(0), X(z), H - bottom + 14);
      g.beginPath(); g.moveTo(X(z), H - bottom); g.lineTo(X(z), H - bottom + 4); g.stroke();
    }
    g.textAlign = "right";
    const yTicks = niceTicks(0, ymax, 4), digits = Math.max(0, -Math.floor(Math.log10(yTicks[1] - yTicks[0] || 1)));
    for (const e of yTicks) {
      g.fillText(e.toFixed(digits), left - 6, Y(e) + 4);
      g.beginPath(); g.moveTo(left - 4, Y(e)); g.lineTo(left, Y(e)); g.stroke();
    }
    if (floor !== null) {
      g.setLineDash([5, 4]); g.strokeStyle = "#aaa";
      g.beginPath(); g.moveTo(left, Y(floor)); g.lineTo(W - right, Y(floor)); g.stroke(); g.setLineDash([]);
      g.textAlign = "left"; g.fillText("the truth's noise floor", left + 4, Y(floor) - 4);
    }
    const legend = $("curve-legend");
    legend.replaceChildren();
    scored.forEach((field) => {
      const k = fields.indexOf(field), colour = CURVE_COLOURS[k % CURVE_COLOURS.length];
      g.strokeStyle = colour; g.lineWidth = k === state.lf ? 2.5 : 1;
      g.beginPath();
      field.entry.score.re.forEach((r, i) => (i ? g.lineTo(X(r.depth), Y(r.re)) : g.moveTo(X(r.depth), Y(r.re))));
      g.stroke();
      const item = Object.assign(document.createElement("span"), {
        textContent: `${fileName(field.entry.source)} (max ${field.entry.score.max_re.toFixed(4)})` });
      item.style.color = colour;
      item.style.fontWeight = k === state.lf ? "bold" : "normal";
      legend.append(item);
    });
    g.lineWidth = 1;
    g.strokeStyle = "#f44"; g.beginPath(); g.moveTo(X(state.depth), top); g.lineTo(X(state.depth), H - bottom); g.stroke();
  }

  // Epipolar image along the line state.epi: one row per view of the central row of views (ordered by u),
  // each sampled bilinearly (zeros outside) at unit steps along the line in the field of view.
  const epiRow = (() => {
    const rowsV = [...new Set(cam.v)];
    const v0 = rowsV.reduce((a, b) => (Math.abs(b) < Math.abs(a) ? b : a));
    return cam.cells.map((cell, i) => i).filter((i) => cam.v[i] === v0).sort((a, b) => cam.u[a] - cam.u[b]);
  })();
  function epiSamples(line) {
    const [x0, y0, x1, y1] = line, n = Math.max(2, Math.round(Math.hypot(x1 - x0, y1 - y0)) + 1);
    return Array.from({ length: n }, (_, s) => [x0 + (x1 - x0) * s / (n - 1), y0 + (y1 - y0) * s / (n - 1)]);
  }
  function epiImage(field, points) {
    const C = D.channels, gy = NY + 2 * field.margin, gx = NX + 2 * field.margin, out = new Float32Array(epiRow.length * points.length * 3);
    epiRow.forEach((layer, r) => points.forEach(([px, py], s) => {
      const x = px + field.margin, y = py + field.margin, xa = Math.floor(x), ya = Math.floor(y), fx = x - xa, fy = y - ya;
      for (let c = 0; c < 3; c++) {
        let acc = 0;
        for (const [yy, wy] of [[ya, 1 - fy], [ya + 1, fy]]) for (const [xx, wx] of [[xa, 1 - fx], [xa + 1, fx]]) {
          if (yy >= 0 && yy < gy && xx >= 0 && xx < gx && wx * wy > 0)
            acc += wy * wx * field.values[((layer * gy + yy) * gx + xx) * C + (C === 1 ? 0 : c)];
        }
        out[(r * points.length + s) * 3 + c] = acc;
      }
    }));
    return out;
  }
  const EPI_ROW_PX = 8, EPI_COL_PX = 2;  // screen pixels per view row and per sample
  function paintEpi(canvasEl, values, n) {
    canvasEl.width = n; canvasEl.height = epiRow.length;
    canvasEl.style.width = `${n * EPI_COL_PX}px`; canvasEl.style.height = `${epiRow.length * EPI_ROW_PX}px`;
    const g = canvasEl.getContext("2d"), image = g.createImageData(n, epiRow.length);
    const gain = Math.pow(2, state.exposure) / D.white;
    for (let m = 0; m < n * epiRow.length; m++) {
      for (let c = 0; c < 3; c++) image.data[4 * m + c] = Math.round(255 * srgb(values[3 * m + c] * gain));
      image.data[4 * m + 3] = 255;
    }
    g.putImageData(image, 0, 0);
  }
  function drawEpi() {
    const line = state.epi || defaultLine(), points = epiSamples(line), n = points.length;
    paintEpi($("epi"), epiImage(current(), points), n);
    $("epi-truth-wrap").classList.toggle("hidden", !truth);
    if (truth) paintEpi($("epi-truth"), epiImage(truth, points), n);
    // The slope of a point at the focus depth: view u_p sees it at x + b u_p / dx (along the line: its x part).
    const guide = $("epi-guide"), g = guide.getContext("2d");
    guide.width = n * EPI_COL_PX; guide.height = epiRow.length * EPI_ROW_PX;
    const [x0, y0, x1, y1] = line, len = Math.hypot(x1 - x0, y1 - y0) || 1;
    const along = (x1 - x0) / len, b = shearOf(state.depth);
    const centre = (n - 1) / 2;
    g.strokeStyle = "#f44"; g.setLineDash([4, 3]); g.beginPath();
    epiRow.forEach((layer, r) => {
      const s = centre + b * cam.u[layer] / cam.pixel_pitch * along * (n - 1) / len;
      const px = (s + 0.5) * EPI_COL_PX, py = (r + 0.5) * EPI_ROW_PX;
      r ? g.lineTo(px, py) : g.moveTo(px, py);
    });
    g.stroke();
    $("epi-caption").textContent = `EPI of ${current().entry.source}${truth ? " (above) and the truth (below)" : ""} along ` +
      `(${line.map((x) => x.toFixed(1)).join(", ")}) px [x0, y0, x1, y1]: one row per view of the central row ` +
      `(u from ${(cam.u[epiRow[0]] * 1e3).toFixed(2)} to ${(cam.u[epiRow[epiRow.length - 1]] * 1e3).toFixed(2)} mm, top to bottom); ` +
      "a point at the focus depth lies on the dashed red slope. Shift-drag on the image to draw another line.";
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
          textContent: `plane ${i + 1}: F = ${(D.stack.distances[i] * 1e3).toFixed(3)} mm, S / w (w = ${w.toFixed(3)})` }));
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

  function fillFacts() {
    const box = $("facts");
    box.replaceChildren();
    const files = [[`light field ${state.lf + 1} of ${fields.length}`, current().entry]];
    if (truth) files.push(["truth", truth.entry]);
    if (D.stack) files.push(["focal stack", D.stack]);
    for (const [role, entry] of files) {
      const list = document.createElement("ul");
      for (const line of entry.facts) list.append(Object.assign(document.createElement("li"), { textContent: line }));
      box.append(Object.assign(document.createElement("h3"), { textContent: `${role}: ${entry.source}` }), list);
    }
    $("header").textContent = JSON.stringify(Object.fromEntries(files.map(([role, entry]) => [role, entry.header])), null, 2);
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
    if (fields.length > 1) p.set("lf", String(state.lf));
    if (state.zoom !== 1) p.set("zoom", short(state.zoom));
    if (state.overlay) p.set("overlay", "1");
    if (state.epi) p.set("epi", state.epi.map((x) => short(x)).join(","));
    if (state.renderer) p.set("renderer", state.renderer);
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
    num("zoom", 1, ZOOM_MAX);
    num("lf", 0, fields.length - 1);
    state.lf = Math.round(state.lf);
    state.overlay = p.get("overlay") === "1" ? 1 : 0;
    const line = (p.get("epi") || "").split(",").map(parseFloat);
    state.epi = line.length === 4 && line.every(Number.isFinite) ? line : null;
    if (p.has("panel")) state.panel = p.get("panel");
    if (p.get("renderer") === "2d") state.renderer = "2d";
    clampView();
  }

  function defaultLine() { return [0, (NY - 1) / 2, NX - 1, (NY - 1) / 2]; }
  let pending = false;
  let factsShown = -1;
  function update() {  // state changed: URL, controls, labels, then one frame
    writeHash();
    $("depth").value = stepOfDepth(state.depth);
    $("aperture").value = state.aperture;
    $("exposure").value = state.exposure;
    $("lightfield").value = String(state.lf);
    $("overlay").checked = !!state.overlay;
    $("depth-value").textContent = mm(state.depth);
    $("aperture-value").textContent = state.aperture > 0 ? `${(state.aperture * 100).toFixed(0)} %` : "pinhole";
    $("exposure-value").textContent = `${state.exposure >= 0 ? "+" : ""}${state.exposure.toFixed(1)} EV`;
    $("viewpoint-value").textContent = `u = ${(state.u * 1e3).toFixed(3)} mm, v = ${(state.v * 1e3).toFixed(3)} mm`;
    $("captions").textContent = panes.map(([name], k) => (k === 0 && D.truth ? `${name}: ${current().entry.source}` : name)).join("  |  ")
      + `  (drawn by ${renderer.name})`;
    readouts();
    document.querySelectorAll(".panel").forEach((el) => el.classList.toggle("hidden", el.id !== `panel-${state.panel}`));
    document.querySelectorAll("#panels button").forEach((b) => b.classList.toggle("active", b.dataset.panel === state.panel));
    if (factsShown !== state.lf) { fillFacts(); factsShown = state.lf; }
    if (!pending) {
      pending = true;
      requestAnimationFrame(() => {
        pending = false;
        renderer.draw(plan());
        drawOverlay();
        drawLegend();
        if (state.panel === "curve") drawCurve();
        if (state.panel === "stack") drawStack();
        if (state.panel === "epi") drawEpi();
      });
    }
  }

  readHash();
  startRenderer();
  layout();

  $("depth").max = STEPS;
  $("depth").addEventListener("input", (e) => { state.depth = depthOfStep(+e.target.value); update(); });
  $("aperture").addEventListener("input", (e) => { state.aperture = +e.target.value; update(); });
  $("exposure").addEventListener("input", (e) => { state.exposure = +e.target.value; update(); });
  fields.forEach((field, k) => $("lightfield").append(Object.assign(document.createElement("option"),
    { value: String(k), textContent: `${k + 1}: ${field.entry.source}` })));
  $("lightfield").disabled = fields.length < 2;
  $("lightfield").addEventListener("change", (e) => { state.lf = +e.target.value; update(); });
  $("overlay").addEventListener("change", (e) => { state.overlay = e.target.checked ? 1 : 0; update(); });
  $("zoom-in").addEventListener("click", () => zoomBy(1.25));
  $("zoom-out").addEventListener("click", () => zoomBy(1 / 1.25));
  $("zoom-reset").addEventListener("click", () => zoomBy(1 / state.zoom));
  window.addEventListener("hashchange", () => { readHash(); layout(); update(); });

  // PNG of the panes as shown (with the overlay when it is on), at the image's own pixel size.
  function exportPNG() {
    const out = document.createElement("canvas");
    out.width = canvas.width; out.height = canvas.height;
    const g = out.getContext("2d");
    g.drawImage(canvas, 0, 0);
    if (state.overlay || state.panel === "epi") g.drawImage(overlay, 0, 0);
    const stem = fileName(current().entry.source).replace(/\.exr$/i, "");
    const link = Object.assign(document.createElement("a"), {
      href: out.toDataURL("image/png"),
      download: `${stem}_${(state.depth * 1e3).toFixed(1)}mm_aperture${Math.round(state.aperture * 100)}.png` });
    link.click();
    return link;
  }
  $("save").addEventListener("click", exportPNG);

  const available = [["curve", "refocusing error", fields.some((f) => f.entry.score)], ["epi", "EPI", true],
                     ["stack", "focal stack", !!D.stack], ["camera", "camera and provenance", true]];
  for (const [name, label, shown] of available) {
    if (!shown) continue;
    const b = Object.assign(document.createElement("button"), { textContent: label });
    b.dataset.panel = name;
    b.addEventListener("click", () => { state.panel = state.panel === name ? "" : name; update(); });
    $("panels").append(b);
  }
  $("title").textContent = fields.length > 1 ? `focalstack viewer: ${fields.length} light fields (${fields.map((f) => fileName(f.entry.source)).join(", ")})`
                                             : `focalstack viewer: ${fileName(fields[0].entry.source)}`;
  document.title = $("title").textContent;

  // Pointer: a drag moves the viewpoint (one image width crosses the whole grid); a press without motion
  // focuses at the depth there; shift-drag draws the EPI line; middle- or ctrl-drag pans a zoomed image.
  const stage = $("stage");
  function imagePoint(e) {  // (pane, x, y) in image pixels under the pointer
    const r = canvas.getBoundingClientRect();
    const x = (e.clientX - r.left) * canvas.width / r.width, y = (e.clientY - r.top) * canvas.height / r.height;
    const pane = Math.floor(x / (NX + GAP));
    return { pane, x: x - pane * (NX + GAP), y, inside: x - pane * (NX + GAP) < NX && y >= 0 && y < NY && pane < panes.length };
  }
  let press = null;
  stage.addEventListener("pointerdown", (e) => {
    stage.setPointerCapture(e.pointerId);
    const mode = e.button === 1 || e.ctrlKey ? "pan" : (e.shiftKey ? "line" : "view");
    press = { mode, x: e.clientX, y: e.clientY, u: state.u, v: state.v, moved: false, start: imagePoint(e),
              scroll: [$("viewport").scrollLeft, $("viewport").scrollTop] };
    if (mode !== "view") e.preventDefault();
  });
  stage.addEventListener("pointermove", (e) => {
    if (!press) return;
    const dx = e.clientX - press.x, dy = e.clientY - press.y;
    if (!press.moved && Math.hypot(dx, dy) < 3) return;
    press.moved = true;
    if (press.mode === "pan") {
      $("viewport").scrollLeft = press.scroll[0] - dx;
      $("viewport").scrollTop = press.scroll[1] - dy;
      return;
    }
    if (press.mode === "line") {
      const end = imagePoint(e), clip = (x, n) => Math.min(n - 1, Math.max(0, x));
      state.epi = [clip(press.start.x, NX), clip(press.start.y, NY), clip(end.x, NX), clip(end.y, NY)];
      state.panel = "epi";
      update();
      return;
    }
    const screen = canvas.getBoundingClientRect().width / canvas.width;  // screen pixels per image pixel
    state.u = press.u + dx / (NX * screen) * 2 * HALF_U;
    state.v = press.v + dy / (NY * screen) * 2 * HALF_V;
    clampView();
    update();
  });
  stage.addEventListener("pointerup", (e) => {
    if (press && !press.moved && press.mode === "view") {
      const at = imagePoint(e);
      if (at.inside) {
        const field = current(), m = Math.floor(at.y) * NX + Math.floor(at.x);
        const confidence = field.confidence[m], z = Math.min(FAR, Math.max(NEAR, field.depth[m]));
        if (confidence < D.low_confidence) {
          $("focus-note").textContent = `no texture to match at (${Math.floor(at.x)}, ${Math.floor(at.y)}): depth confidence ` +
            `${confidence.toFixed(2)} is below ${D.low_confidence}, so the focus stays at ${mm(state.depth)}`;
        } else {
          state.depth = z;
          $("focus-note").textContent = `focused at ${mm(z)}, the depth estimated at (${Math.floor(at.x)}, ` +
            `${Math.floor(at.y)}) (confidence ${confidence.toFixed(2)})`;
        }
        update();
      }
    }
    press = null;
  });
  stage.addEventListener("wheel", (e) => {
    e.preventDefault();
    zoomBy(e.deltaY < 0 ? 1.25 : 1 / 1.25, e.clientX, e.clientY);
  }, { passive: false });
  stage.addEventListener("keydown", (e) => {
    const step = cam.du / 4, moves = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] };
    if (e.key === "+" || e.key === "=") { zoomBy(1.25); return; }
    if (e.key === "-") { zoomBy(1 / 1.25); return; }
    if (e.key === "0") { zoomBy(1 / state.zoom); return; }
    if (!(e.key in moves)) return;
    e.preventDefault();
    state.u += moves[e.key][0]; state.v += moves[e.key][1];
    clampView();
    update();
  });

  // Frames per second of refocusing: `frames` depth steps across the working range, one per animation frame,
  // each drawn and finished (WebGL: readPixels waits for the GPU). Also the mean draw time alone.
  function benchmark(frames) {
    return new Promise((resolve) => {
      let i = 0, start = null, busy = 0;
      function step() {
        const t = performance.now();
        if (start === null) start = t;
        state.depth = depthOfStep(Math.round((i / Math.max(1, frames - 1)) * STEPS));
        renderer.draw(plan());
        renderer.finish();
        busy += performance.now() - t;
        if (++i < frames) { requestAnimationFrame(step); return; }
        const seconds = (performance.now() - start) / 1000;
        update();
        resolve({ fps: frames / seconds, draw_ms: busy / frames, frames, renderer: renderer.name });
      }
      requestAnimationFrame(step);
    });
  }

  update();
  window.focalstackViewer = { state, benchmark, exportPNG, renderer: () => renderer.name, ready: true };
})().catch((error) => {
  document.getElementById("error").textContent = `The viewer failed: ${error.message}`;
  console.error(error);
});
