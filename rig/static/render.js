// What the operator sees in the headset, drawn with WebGL2: the calibrated table's outline,
// the garment's outline and keypoints (line lists in local-floor from the bridge's
// `geometry` message), and a status panel (a 2-D canvas as a texture) above the left hand,
// turned to the eyes.

const LINE_VS = `#version 300 es
uniform mat4 projection, view;
in vec3 position;
void main() { gl_Position = projection * view * vec4(position, 1.0); }`;
const LINE_FS = `#version 300 es
precision mediump float;
uniform vec3 color;
out vec4 fragColor;
void main() { fragColor = vec4(color, 1.0); }`;
const PANEL_VS = `#version 300 es
uniform mat4 projection, view, model;
in vec2 corner;
out vec2 uv;
void main() { uv = vec2(corner.x + 0.5, 0.5 - corner.y); gl_Position = projection * view * model * vec4(corner * vec2(0.24, 0.12), 0.0, 1.0); }`;
const PANEL_FS = `#version 300 es
precision mediump float;
uniform sampler2D panel;
in vec2 uv;
out vec4 fragColor;
void main() { fragColor = texture(panel, uv); }`;

function program(gl, vsText, fsText) {
  const shaders = [[gl.VERTEX_SHADER, vsText], [gl.FRAGMENT_SHADER, fsText]].map(([type, text]) => {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, text);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
    return shader;
  });
  const prog = gl.createProgram();
  shaders.forEach((s) => gl.attachShader(prog, s));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
  return prog;
}

// Column-major 4x4 products, as WebXR's matrices are.
function multiply(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
  }
  return out;
}

// A panel at `at` (world) turned to face `eye`, upright: its +z towards the eye, +x level.
function facing(at, eye) {
  let z = [eye.x - at[0], eye.y - at[1], eye.z - at[2]];
  const zl = Math.hypot(...z) || 1;
  z = z.map((v) => v / zl);
  let x = [z[2], 0, -z[0]]; // up x z
  const xl = Math.hypot(...x) || 1;
  x = x.map((v) => v / xl);
  const y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
  return new Float32Array([...x, 0, ...y, 0, ...z, 0, ...at, 1]);
}

export class Renderer {
  constructor(gl) {
    this.gl = gl;
    this.lineProgram = program(gl, LINE_VS, LINE_FS);
    this.panelProgram = program(gl, PANEL_VS, PANEL_FS);
    this.lines = [];
    this.quad = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.quad);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-0.5, -0.5, 0.5, -0.5, -0.5, 0.5, 0.5, 0.5]), gl.STATIC_DRAW);
    this.texture = gl.createTexture();
    this.canvas = document.createElement('canvas');
    this.canvas.width = 512;
    this.canvas.height = 256;
    this.panelInWorld = null;
  }

  setLines(lines) {
    const gl = this.gl;
    this.lines.forEach((l) => gl.deleteBuffer(l.buffer));
    this.lines = lines.map((line) => {
      const buffer = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(line.points.flat()), gl.STATIC_DRAW);
      return { buffer, count: line.points.length, mode: line.closed ? gl.LINE_LOOP : gl.LINE_STRIP, rgb: line.rgb };
    });
  }

  setPanel(rows) {
    const ctx = this.canvas.getContext('2d');
    ctx.fillStyle = 'rgba(17, 22, 28, 0.85)';
    ctx.fillRect(0, 0, 512, 256);
    ctx.font = '30px sans-serif';
    rows.forEach(([text, color], i) => {
      ctx.fillStyle = color;
      ctx.fillText(text, 18, 42 + i * 40, 476);
    });
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.texture);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, this.canvas);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  }

  // The panel floats 15 cm above the left grip, facing the eyes; without a left controller
  // it stays where the head first looked.
  placePanel(leftGrip, head) {
    if (!head) return;
    if (leftGrip) {
      const p = leftGrip.position;
      this.panelInWorld = facing([p.x, p.y + 0.15, p.z], head.position);
    } else if (!this.panelInWorld) {
      const ahead = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, -0.2, -0.8, 1]);
      const m = multiply(head.matrix, ahead);
      this.panelInWorld = facing([m[12], m[13], m[14]], head.position);
    }
  }

  draw(view) {
    const gl = this.gl;
    const projection = view.projectionMatrix;
    const viewMatrix = view.transform.inverse.matrix;
    gl.useProgram(this.lineProgram);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.lineProgram, 'projection'), false, projection);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.lineProgram, 'view'), false, viewMatrix);
    const position = gl.getAttribLocation(this.lineProgram, 'position');
    gl.enableVertexAttribArray(position);
    for (const line of this.lines) {
      gl.uniform3fv(gl.getUniformLocation(this.lineProgram, 'color'), line.rgb);
      gl.bindBuffer(gl.ARRAY_BUFFER, line.buffer);
      gl.vertexAttribPointer(position, 3, gl.FLOAT, false, 0, 0);
      gl.drawArrays(line.mode, 0, line.count);
    }
    if (!this.panelInWorld) return;
    gl.useProgram(this.panelProgram);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.panelProgram, 'projection'), false, projection);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.panelProgram, 'view'), false, viewMatrix);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.panelProgram, 'model'), false, this.panelInWorld);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.texture);
    gl.uniform1i(gl.getUniformLocation(this.panelProgram, 'panel'), 0);
    const corner = gl.getAttribLocation(this.panelProgram, 'corner');
    gl.enableVertexAttribArray(corner);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.quad);
    gl.vertexAttribPointer(corner, 2, gl.FLOAT, false, 0, 0);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  }
}
