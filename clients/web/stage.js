// The 3D stage: renderer, a camera that follows the character, lights, a ground grid that
// moves with the character (so it never ends), the drawn and sent paths and the root's trail.
// World units are the model's (centimetres for the bundled model), Y up, ground at y = 0.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const BACKGROUND = 0x1b1f24;
const TRAIL_FRAMES = 900;
const CLICK_SLOP_PX = 5; // a pointer that moves further between down and up is a drag
const GRID_CELLS = 60; // cells across the grid
const GRID_MAJOR = 5; // every 5th line is brighter

/**
 * A square grid on y = 0 of `cells` cells of `cell` units, centred on the origin, every line
 * split into one segment per cell: a software renderer (SwiftShader, headless Chromium) drops
 * whole lines that pass behind the camera, and short segments leave only those behind it out.
 */
function groundGrid(cell, cells) {
  const half = (cell * cells) / 2;
  const positions = [];
  const colours = [];
  const [major, minor] = [new THREE.Color(0x9aa5b4), new THREE.Color(0x56606d)];
  for (let i = 0; i <= cells; i++) {
    const u = -half + i * cell;
    const c = (i - cells / 2) % GRID_MAJOR === 0 ? major : minor; // the line through 0 is major
    for (let k = 0; k < cells; k++) {
      const [a, b] = [-half + k * cell, -half + (k + 1) * cell];
      positions.push(u, 0, a, u, 0, b, a, 0, u, b, 0, u);
      for (let n = 0; n < 4; n++) colours.push(c.r, c.g, c.b);
    }
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.Float32BufferAttribute(positions, 3));
  geometry.setAttribute("color", new THREE.Float32BufferAttribute(colours, 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
}

function line(colour, maxPoints) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(maxPoints * 3), 3));
  geometry.setDrawRange(0, 0);
  const result = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: colour }));
  result.frustumCulled = false;
  return result;
}

function setLine(target, points, y) {
  const attribute = target.geometry.getAttribute("position");
  const n = Math.min(points.length, attribute.count);
  for (let i = 0; i < n; i++) attribute.setXYZ(i, points[i][0], y, points[i][1]);
  attribute.needsUpdate = true;
  target.geometry.setDrawRange(0, n);
}

export class Stage {
  /** container: the element the canvas fills; size: the character's height in world units. */
  constructor(container, size) {
    this.container = container;
    this.size = size;
    this.cell = 10 ** Math.round(Math.log10(size / 2)); // 100 (1 m) for a 1.7 m character
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.renderer.shadowMap.enabled = true;
    this.renderer.shadowMap.type = THREE.PCFSoftShadowMap;
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.scene.fog = new THREE.Fog(BACKGROUND, size * 8, size * 30);
    this.camera = new THREE.PerspectiveCamera(40, 1, size * 0.02, size * 200);
    this.camera.position.set(size * 1.3, size * 0.9, size * 2.3);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0, size * 0.5, 0);
    this.controls.enableDamping = true;
    this.controls.maxPolarAngle = Math.PI * 0.495; // stay above the ground
    this.following = true;
    this.onGroundClick = null;
    this.addLights();
    this.addGround();
    this.addPaths();
    this.listen();
    this.resize();
  }

  addLights() {
    this.scene.add(new THREE.HemisphereLight(0xdfe8ff, 0x3a3f46, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 2.2);
    const s = this.size;
    sun.position.set(s * 1.2, s * 3, s * 1.6);
    sun.castShadow = true;
    sun.shadow.mapSize.set(1024, 1024);
    Object.assign(sun.shadow.camera, { left: -s, right: s, top: s, bottom: -s, near: s * 0.1, far: s * 8 });
    this.sun = sun;
    this.scene.add(sun, sun.target);
  }

  addGround() {
    const span = this.cell * GRID_CELLS;
    const ground = new THREE.Mesh(
      new THREE.PlaneGeometry(span * 4, span * 4).rotateX(-Math.PI / 2),
      // Pushed back in depth so the grid lines just above it never fight it for pixels.
      new THREE.MeshStandardMaterial({
        color: 0x262b31,
        roughness: 1,
        polygonOffset: true,
        polygonOffsetFactor: 2,
        polygonOffsetUnits: 2,
      }),
    );
    ground.receiveShadow = true;
    this.grid = groundGrid(this.cell, GRID_CELLS);
    this.grid.position.y = this.size * 0.002;
    this.ground = ground;
    this.scene.add(ground, this.grid);
    this.plane = new THREE.Plane(new THREE.Vector3(0, 1, 0), 0);
  }

  addPaths() {
    this.trail = line(0x7d8a99, TRAIL_FRAMES);
    this.trailPoints = [];
    this.draft = line(0xffd54a, 256);
    this.sent = line(0x5be37d, 20000);
    this.markers = new THREE.Group();
    this.disc = new THREE.CircleGeometry(this.size * 0.025, 20).rotateX(-Math.PI / 2);
    this.discMaterial = new THREE.MeshBasicMaterial({ color: 0xffd54a });
    this.scene.add(this.trail, this.draft, this.sent, this.markers);
  }

  listen() {
    window.addEventListener("resize", () => this.resize());
    const canvas = this.renderer.domElement;
    let down = null;
    canvas.addEventListener("pointerdown", (e) => (down = [e.clientX, e.clientY]));
    canvas.addEventListener("pointerup", (e) => {
      if (!down || !this.onGroundClick) return;
      const moved = Math.hypot(e.clientX - down[0], e.clientY - down[1]);
      down = null;
      const point = moved <= CLICK_SLOP_PX ? this.groundPoint(e.clientX, e.clientY) : null;
      if (point) this.onGroundClick([point.x, point.z]);
    });
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.container;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / Math.max(h, 1);
    this.camera.updateProjectionMatrix();
  }

  /** The ground (y = 0) point under a pointer, or null when the ray misses it. */
  groundPoint(clientX, clientY) {
    const rect = this.renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(
      ((clientX - rect.left) / rect.width) * 2 - 1,
      -((clientY - rect.top) / rect.height) * 2 + 1,
    );
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    return ray.ray.intersectPlane(this.plane, new THREE.Vector3());
  }

  /** The camera's forward direction on the ground, a unit [x, z] (its up, when it looks
   * straight down): steering is relative to it. */
  groundForward() {
    const d = this.controls.target.clone().sub(this.camera.position);
    if (Math.hypot(d.x, d.z) < 1e-6 * d.length()) d.set(0, 1, 0).applyQuaternion(this.camera.quaternion);
    const n = Math.hypot(d.x, d.z) || 1;
    return [d.x / n, d.z / n];
  }

  /** Move camera and target with the character (root), smoothed over about 0.25 s. */
  follow(root, dt) {
    const goal = new THREE.Vector3(root.x, Math.max(root.y - this.size * 0.1, this.size * 0.3), root.z);
    const step = goal.sub(this.controls.target).multiplyScalar(1 - Math.exp(-dt * 4));
    if (this.following) {
      this.controls.target.add(step);
      this.camera.position.add(step);
    }
    const c = this.cell * GRID_MAJOR; // moved by whole major cells, so its lines stay put
    this.grid.position.set(Math.round(root.x / c) * c, this.grid.position.y, Math.round(root.z / c) * c);
    this.ground.position.set(root.x, 0, root.z);
    this.sun.target.position.set(root.x, 0, root.z);
    this.sun.position.set(root.x + this.size * 1.2, this.size * 3, root.z + this.size * 1.6);
  }

  addTrail(root) {
    this.trailPoints.push([root[0], root[2]]);
    if (this.trailPoints.length > TRAIL_FRAMES) this.trailPoints.shift();
    setLine(this.trail, this.trailPoints, this.size * 0.002);
  }

  clearTrail() {
    this.trailPoints = [];
    setLine(this.trail, [], 0);
  }

  /** The path being drawn: xz points, each marked with a disc. */
  showDraft(points) {
    setLine(this.draft, points, this.size * 0.004);
    this.markers.clear();
    for (const [x, z] of points) {
      const marker = new THREE.Mesh(this.disc, this.discMaterial);
      marker.position.set(x, this.size * 0.004, z);
      this.markers.add(marker);
    }
  }

  /** The trajectory sent to the server: one xz point per frame. */
  showSent(points) {
    setLine(this.sent, points, this.size * 0.003);
  }

  render() {
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
  }
}
