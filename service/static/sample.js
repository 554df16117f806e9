// A sample model for people without a mesh at hand: an icosphere with three bumps of
// different sizes and a ridge, written as OBJ text. Built here, so the demo ships no
// model file and works with nothing but the service.

function icosphere(subdivisions) {
  const t = (1 + Math.sqrt(5)) / 2;
  const vertices = [
    [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
    [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
    [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
  ].map(unit);
  let faces = [
    [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
    [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
    [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
    [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
  ];
  for (let s = 0; s < subdivisions; s++) {
    const midpoints = new Map(); // edge "a,b" -> new vertex index, shared by both faces
    const mid = (a, b) => {
      const key = a < b ? `${a},${b}` : `${b},${a}`;
      if (!midpoints.has(key)) {
        const [p, q] = [vertices[a], vertices[b]];
        vertices.push(unit([p[0] + q[0], p[1] + q[1], p[2] + q[2]]));
        midpoints.set(key, vertices.length - 1);
      }
      return midpoints.get(key);
    };
    faces = faces.flatMap(([a, b, c]) => {
      const [ab, bc, ca] = [mid(a, b), mid(b, c), mid(c, a)];
      return [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]];
    });
  }
  return { vertices, faces };
}

function unit([x, y, z]) {
  const n = Math.hypot(x, y, z);
  return [x / n, y / n, z / n];
}

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

/** The sample as a File, ready for the same upload path as a dropped file. */
export function sampleFile() {
  const { vertices, faces } = icosphere(5);
  // [direction, height, angular width]: one sharp small bump, one broad, one medium.
  // Placed on the side the viewer's camera starts on, direction (0.35, 0.3, 1).
  const bumps = [
    [unit([0.8, 0.7, 0.9]), 0.22, 0.12],
    [unit([-0.8, 0.3, 0.9]), 0.3, 0.35],
    [unit([0.7, -0.6, 0.9]), 0.15, 0.2],
  ];
  const lines = ["# Salience demo sample: icosphere with three bumps and a ridge"];
  for (const v of vertices) {
    let r = 1;
    for (const [d, h, w] of bumps) r += h * Math.exp(-((Math.acos(Math.min(1, dot(v, d))) / w) ** 2));
    // A thin ridge down the front of the lower half (x ≈ 0, y < 0, z > 0).
    if (v[1] < 0 && v[2] > 0) r += 0.06 * Math.exp(-((v[0] / 0.04) ** 2)) * Math.min(1, -v[1] * 3);
    lines.push(`v ${(v[0] * r).toFixed(6)} ${(v[1] * r).toFixed(6)} ${(v[2] * r).toFixed(6)}`);
  }
  for (const [a, b, c] of faces) lines.push(`f ${a + 1} ${b + 1} ${c + 1}`);
  return new File([lines.join("\n") + "\n"], "sample-bumps.obj", { type: "model/obj" });
}
