// The character: a three.js bone hierarchy built from GET /skeleton, posed by a frame's local
// quaternions. This is the mapping a game engine does onto its own rig:
//
//   node j:  position = offset_j (static, in the parent's frame), quaternion = frame.rotations[j]
//   root:    world position = frame.root, whatever the joints above it do
//
// Joints above the root (parent -1, e.g. joint_Root) stay at their rest offsets; their rotation
// still turns the root and everything below it. Each bone is a mesh attached to its parent
// node, spanning the parent's origin to the child's offset, so it needs no per-frame update.

import * as THREE from "three";

const UP = new THREE.Vector3(0, 1, 0);
const SIDE_COLOURS = { left: 0x4ea1ff, right: 0xff9f43, centre: 0xd9dde3 };

/** Colour only: a joint named like Hand_L or LeftHand is drawn blue, its mirror orange. */
function side(name) {
  if (/(^|[_\s.])(l|left)([_\s.]|$)|left/i.test(name)) return "left";
  if (/(^|[_\s.])(r|right)([_\s.]|$)|right/i.test(name)) return "right";
  return "centre";
}

/** below[j]: j is the root or a descendant of it (those are drawn). */
function subtree(joints, root) {
  const below = joints.map(() => null);
  const visit = (j) => {
    if (below[j] === null) {
      const p = joints[j].parent;
      below[j] = j === root || (p >= 0 && visit(p));
    }
    return below[j];
  };
  joints.forEach((_, j) => visit(j));
  return below;
}

/**
 * The rest pose's largest extent below the root (identity rotations), to size bones and the
 * grid: about the character's height whether its rest pose stands up or, like the bundled
 * model's, lies along x (its Hips rotation stands it up).
 */
function restSize(joints, root, below) {
  const pos = joints.map(() => null);
  const at = (j) => {
    if (pos[j] === null) {
      const offset = new THREE.Vector3(...joints[j].offset);
      pos[j] = j === root ? new THREE.Vector3() : at(joints[j].parent).clone().add(offset);
    }
    return pos[j];
  };
  const box = new THREE.Box3().setFromPoints(joints.flatMap((_, j) => (below[j] ? [at(j)] : [])));
  const extent = box.getSize(new THREE.Vector3());
  const size = Math.max(extent.x, extent.y, extent.z);
  return size > 1e-6 ? size : 1;
}

export class Rig {
  constructor(skeleton) {
    const { joints, root } = skeleton;
    this.root = root;
    this.below = subtree(joints, root);
    this.size = restSize(joints, root, this.below);
    this.group = new THREE.Group();
    this.nodes = joints.map((j) => {
      const node = new THREE.Object3D();
      node.name = j.name;
      node.position.set(...j.offset);
      return node;
    });
    joints.forEach((j, i) => (j.parent < 0 ? this.group : this.nodes[j.parent]).add(this.nodes[i]));
    this.build(joints);
    this.inverse = new THREE.Matrix4();
    this.posed = false;
  }

  build(joints) {
    const r = this.size * 0.022;
    const bone = new THREE.CylinderGeometry(0.55, 1, 1, 10).translate(0, 0.5, 0);
    const ball = new THREE.SphereGeometry(1, 16, 12);
    const materials = Object.fromEntries(
      Object.entries(SIDE_COLOURS).map(([k, c]) => [
        k,
        new THREE.MeshStandardMaterial({ color: c, roughness: 0.55 }),
      ]),
    );
    joints.forEach((j, i) => {
      if (!this.below[i]) return;
      const material = materials[side(j.name)];
      const sphere = new THREE.Mesh(ball, material);
      sphere.scale.setScalar(/head/i.test(j.name) ? r * 2.6 : r * 1.35);
      sphere.castShadow = true;
      this.nodes[i].add(sphere);
      if (i === this.root || !this.below[j.parent]) return;
      const offset = new THREE.Vector3(...j.offset);
      const length = offset.length();
      if (length < 1e-6) return;
      const mesh = new THREE.Mesh(bone, material);
      mesh.quaternion.setFromUnitVectors(UP, offset.clone().divideScalar(length));
      mesh.scale.set(r, length, r);
      mesh.castShadow = true;
      this.nodes[j.parent].add(mesh);
    });
  }

  /** Pose from a frame: rotations (J, 4) as (w, x, y, z), root (3,) in world units. */
  pose(frame) {
    frame.rotations.forEach(([w, x, y, z], j) => this.nodes[j].quaternion.set(x, y, z, w));
    const node = this.nodes[this.root];
    node.parent.updateWorldMatrix(true, false);
    this.inverse.copy(node.parent.matrixWorld).invert();
    node.position.set(...frame.root).applyMatrix4(this.inverse);
    this.group.updateMatrixWorld(true);
    this.posed = true;
  }

  /** World position of the root joint. */
  rootPosition(out = new THREE.Vector3()) {
    return this.nodes[this.root].getWorldPosition(out);
  }

  /** Bounding box on screen, in CSS pixels, of the drawn joints: {x, y, w, h}. */
  screenBox(camera, width, height) {
    const p = new THREE.Vector3();
    let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
    this.nodes.forEach((node, j) => {
      if (!this.below[j]) return;
      node.getWorldPosition(p).project(camera);
      const [x, y] = [((p.x + 1) / 2) * width, ((1 - p.y) / 2) * height];
      [x0, y0, x1, y1] = [Math.min(x0, x), Math.min(y0, y), Math.max(x1, x), Math.max(y1, y)];
    });
    return { x: x0, y: y0, w: x1 - x0, h: y1 - y0 };
  }
}
