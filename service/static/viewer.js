// The 3D view: the saliency GLB and its LODs (or an integration job's point set),
// recoloured on the client from the float saliency attributes, with one shared camera so
// that levels can be compared in place or side by side.
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { PLYLoader } from "three/addons/loaders/PLYLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

export const BACKGROUND = "#1d2127";

// The GLB's `_SALIENCY_<METHOD>` attributes; GLTFLoader lower-cases custom names.
const PREFIX = "_saliency_";

/** The glTF attribute name (as three.js spells it) of a method's saliency. */
export function attributeFor(method) {
  return (PREFIX + method.toUpperCase().replace(/[^A-Z0-9_]/g, "_")).toLowerCase();
}

// sRGB in [0, 1] to linear RGB (IEC 61966-2-1): three.js treats vertex colours as
// linear, as glTF's COLOR_0 is, and encodes to sRGB on output.
// What the view colours: meshes, and the points of integrated.glb.
const drawn = (o) => o.isMesh || o.isPoints;

const toLinear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);

/** A colour map's 256 sRGB entries (from /v1/colormaps) as a flat linear table. */
export function linearTable(srgb) {
  const out = new Float32Array(srgb.length * 3);
  srgb.forEach((rgb, i) => rgb.forEach((c, k) => { out[i * 3 + k] = toLinear(c); }));
  return out;
}

export class Viewer {
  constructor(container, { onChange } = {}) {
    this.container = container;
    this.onChange = onChange || (() => {});
    // Throws without WebGL; the caller says so on the page.
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.renderer.setScissorTest(true);
    container.prepend(this.renderer.domElement);

    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1000);
    // Light that follows the camera, so whatever faces the viewer is lit; the ambient
    // share keeps faces turned away readable. Face-on, a colour shows close to its
    // legend value (Lambert: (1 + 2.1) / π ≈ 1).
    this.scene.add(new THREE.AmbientLight(0xffffff, 1.0));
    const key = new THREE.DirectionalLight(0xffffff, 2.1);
    key.position.set(0.5, 0.8, 1);
    this.camera.add(key);
    this.scene.add(this.camera);
    // One material for every level: plain, so that input textures do not hide the map.
    this.material = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
    this.pointMaterial = new THREE.PointsMaterial({ vertexColors: true, size: 2, sizeAttenuation: false });

    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.render()); // render on demand
    this.loader = new GLTFLoader();
    this.levels = [];
    this.view = { attribute: null, table: null, colormap: null, level: 0, compare: false };
    new ResizeObserver(() => this.render()).observe(container);
  }

  /** Show a job: `urls[0]` is saliency.glb, `urls[i]` LOD i. Resolves once level 0 shows. */
  async load(urls, headers) {
    for (const level of this.levels) if (level.root) this.scene.remove(level.root);
    if (this.points) this.scene.remove(this.points);
    this.points = null;
    this.loader.setRequestHeader(headers || {});
    this.levels = urls.map((url) => ({ url, promise: null, root: null }));
    this.view.level = 0;
    const root = await this.level(0);
    this.frame(root);
    this.apply();
    // Fetch the LODs now so that the slider answers at once.
    this.levels.slice(1).forEach((_, i) => this.level(i + 1).catch(() => {}));
    return this.methods();
  }

  level(i) {
    const level = this.levels[i];
    level.promise ??= this.loader.loadAsync(level.url).then((gltf) => {
      level.root = gltf.scene;
      level.root.visible = false;
      level.root.traverse((o) => {
        if (!drawn(o)) return;
        o.material = o.isPoints ? this.pointMaterial : this.material;
        // Keep the server's COLOR_0 aside: check() compares the client's colours to it.
        o.userData.serverColor = o.geometry.getAttribute("color");
        if (o.isMesh && !o.geometry.getAttribute("normal")) o.geometry.computeVertexNormals();
      });
      // Every level sits where level 0 does (frame() moved it to the origin).
      if (this.offset) level.root.position.copy(this.offset);
      // A level of a job that is no longer shown arrives too late to be added.
      if (this.levels.includes(level)) this.scene.add(level.root);
      this.recolour(level.root);
      return level.root;
    });
    return level.promise;
  }

  /** Show samples.ply (the job's blue-noise samples) over every level as white dots,
   *  lifted a little along their normals so that the surface does not hide them. */
  async loadPoints(url, headers, visible) {
    const loader = new PLYLoader();
    loader.setRequestHeader(headers || {});
    const geometry = await loader.loadAsync(url);
    geometry.computeBoundingSphere();
    const lift = geometry.boundingSphere.radius * 0.004;
    const position = geometry.getAttribute("position");
    const normal = geometry.getAttribute("normal");
    for (let i = 0; normal && i < position.count; i++) {
      position.setXYZ(i, position.getX(i) + lift * normal.getX(i),
        position.getY(i) + lift * normal.getY(i), position.getZ(i) + lift * normal.getZ(i));
    }
    const material = new THREE.PointsMaterial({ color: 0xffffff, size: 2.5, sizeAttenuation: false });
    this.points = new THREE.Points(geometry, material);
    if (this.offset) this.points.position.copy(this.offset);
    this.points.visible = visible;
    this.scene.add(this.points);
    this.render();
  }

  /** Method names whose saliency attribute is in level 0. */
  methods() {
    const names = new Set();
    this.levels[0].root?.traverse((o) => {
      if (!drawn(o)) return;
      for (const name of Object.keys(o.geometry.attributes)) {
        if (name.startsWith(PREFIX)) names.add(name);
      }
    });
    return [...names];
  }

  // Centre the model at the origin (where the light points) and fit the camera to it.
  frame(root) {
    const centre = new THREE.Box3().setFromObject(root).getCenter(new THREE.Vector3());
    // The farthest vertex from the box centre: tighter than the box's half-diagonal
    // (which is √3 × a sphere's radius), so the model fills the view.
    let radius = 0;
    const p = new THREE.Vector3();
    root.updateWorldMatrix(false, true);
    root.traverse((o) => {
      if (!drawn(o)) return;
      const position = o.geometry.getAttribute("position");
      for (let i = 0; i < position.count; i++) {
        radius = Math.max(radius, p.fromBufferAttribute(position, i).applyMatrix4(o.matrixWorld).distanceTo(centre));
      }
    });
    radius ||= 1;
    this.offset = centre.negate();
    root.position.copy(this.offset);
    const distance = radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2)) * 1.08;
    this.camera.position.set(0.35, 0.3, 1).normalize().multiplyScalar(distance);
    this.camera.near = distance / 100;
    this.camera.far = distance * 100;
    this.controls.target.set(0, 0, 0);
    this.controls.update();
  }

  /** Change what is shown: any of {attribute, table, colormap, level, compare, wireframe}. */
  async set(changes) {
    const recolour = "attribute" in changes || "table" in changes;
    Object.assign(this.view, changes);
    if ("wireframe" in changes) this.material.wireframe = changes.wireframe;
    if ("points" in changes && this.points) this.points.visible = changes.points;
    if (recolour) for (const level of this.levels) if (level.root) this.recolour(level.root);
    this.container.dataset.view = ""; // not ready until the level below has rendered
    await this.level(this.view.level);
    this.apply();
  }

  // Colour every vertex by the chosen attribute through the chosen map: index
  // round(v · 255), as the server's workers/colormaps.py does for COLOR_0.
  recolour(root) {
    const { attribute, table } = this.view;
    if (!attribute || !table) return;
    root.traverse((o) => {
      if (!drawn(o)) return;
      const values = o.geometry.getAttribute(attribute);
      const n = o.geometry.getAttribute("position").count;
      const colours = new Float32Array(n * 3).fill(0.5); // grey where a method is absent
      if (values) {
        for (let i = 0; i < n; i++) {
          const v = Math.min(Math.max(values.getX(i), 0), 1) || 0;
          const j = Math.round(v * 255) * 3;
          colours[i * 3] = table[j];
          colours[i * 3 + 1] = table[j + 1];
          colours[i * 3 + 2] = table[j + 2];
        }
      }
      o.geometry.setAttribute("color", new THREE.BufferAttribute(colours, 3));
    });
  }

  apply() {
    this.render();
    const v = this.view;
    const name = v.attribute ? v.attribute.slice(PREFIX.length) : "";
    // What is on screen, for people reading the DOM and for the browser test.
    this.container.dataset.view =
      `${name} ${v.colormap} ${v.level} ${v.compare && v.level > 0 ? "side" : "single"}`;
    this.onChange(v);
  }

  render() {
    const { clientWidth: w, clientHeight: h } = this.container;
    if (!w || !h || !this.levels.length) return;
    const size = this.renderer.getSize(new THREE.Vector2());
    if (size.x !== w || size.y !== h) this.renderer.setSize(w, h, false);
    const side = this.view.compare && this.view.level > 0;
    const views = side ? [[0, 0, w / 2], [this.view.level, w / 2, w / 2]]
      : [[this.view.level, 0, w]];
    for (const [index, x, width] of views) {
      for (const [i, level] of this.levels.entries()) if (level.root) level.root.visible = i === index;
      this.camera.aspect = width / h;
      // frame() fits the model vertically; in a view narrower than tall (side by side)
      // zoom out so that it fits across as well.
      this.camera.zoom = Math.min(1, this.camera.aspect);
      this.camera.updateProjectionMatrix();
      this.renderer.setViewport(x, 0, width, h);
      this.renderer.setScissor(x, 0, width, h);
      this.renderer.render(this.scene, this.camera);
    }
  }

  /** Largest difference between the client's colours and the server's COLOR_0 on
   *  level 0 (0 when the view shows the job's own color_by and colormap). */
  check() {
    let worst = 0;
    this.levels[0].root.traverse((o) => {
      if (!drawn(o) || !o.userData.serverColor) return;
      const mine = o.geometry.getAttribute("color");
      const theirs = o.userData.serverColor;
      for (let i = 0; i < mine.count; i++) {
        for (const k of [0, 1, 2]) {
          worst = Math.max(worst, Math.abs(mine.getComponent(i, k) - theirs.getComponent(i, k)));
        }
      }
    });
    return worst;
  }
}
