# A Skeleton node built from GET /skeleton and posed from stream frames (README.md, "The rig").
#
#   bone j      joint j of /skeleton (its order is topological: a parent before its children)
#   rest        bone j's rest is its offset from its parent, without rotation, model units (cm)
#   pose        bone j's pose is the frame's local rotation q_j, sent as (w, x, y, z); Godot's
#               Quat constructor takes (x, y, z, w). Both act on column vectors, Y up.
#   root        the frame's `root` is the world position of joint `root`, so that bone's pose
#               also translates: to that position in its parent's space, less its rest offset
#   carriers    the joints above the root: static, at their rest offsets, but their rotations
#               still turn the root's subtree (docs/protocol.md, "Posing a rig from a frame")
#
# Godot then computes global = parent global * rest * pose, which is the server's FK.
extends Reference

var skeleton := Skeleton.new()
var names := PoolStringArray()
var parents := PoolIntArray()
var offsets := []  # Vector3 per joint
var root := -1
var carriers := []  # the root's ancestors, the top one first
var body := []  # per joint: true for the root and the joints below it


# Add one bone per joint of a GET /skeleton reply. Returns "" or what is wrong.
func build(data) -> String:
	if typeof(data) != TYPE_DICTIONARY or not data.has("joints") or not data.has("root"):
		return "GET /skeleton: expected an object with joints and root"
	var joints: Array = data["joints"]
	root = int(data["root"])
	if root < 0 or root >= joints.size():
		return "GET /skeleton: root %d out of range for %d joints" % [root, joints.size()]
	for j in range(joints.size()):
		var joint = joints[j]
		if typeof(joint) != TYPE_DICTIONARY or not _has_keys(joint, ["name", "parent", "offset"]):
			return "GET /skeleton: joint %d lacks name, parent or offset" % j
		var parent := int(joint["parent"])
		if parent < -1 or parent >= j:
			return "GET /skeleton: joint %s: parent %d is not an earlier joint" % [joint["name"], parent]
		var offset = _vector(joint["offset"])
		if offset == null:
			return "GET /skeleton: joint %s: offset is not [x, y, z]" % joint["name"]
		skeleton.add_bone(joint["name"])
		skeleton.set_bone_parent(j, parent)
		skeleton.set_bone_rest(j, Transform(Basis(), offset))
		names.append(joint["name"])
		parents.append(parent)
		offsets.append(offset)
		body.append(j == root or (parent >= 0 and body[parent]))
	var k := parents[root]
	while k >= 0:
		carriers.push_front(k)
		k = parents[k]
	return ""


# Pose every bone from one frame message. Returns "" or what is wrong.
func apply(frame: Dictionary) -> String:
	var rotations = frame.get("rotations")
	var world = _vector(frame.get("root"))
	if typeof(rotations) != TYPE_ARRAY or rotations.size() != names.size():
		return "frame %s: expected %d rotations" % [frame.get("seq"), names.size()]
	if world == null:
		return "frame %s: root is not [x, y, z]" % frame.get("seq")
	var quats := []
	for r in rotations:
		if typeof(r) != TYPE_ARRAY or r.size() != 4:
			return "frame %s: a rotation is not [w, x, y, z]" % frame.get("seq")
		quats.append(Quat(r[1], r[2], r[3], r[0]).normalized())  # (w, x, y, z) on the wire
	for j in range(quats.size()):
		skeleton.set_bone_pose(j, Transform(Basis(quats[j]), Vector3()))
	var local: Vector3 = _carrier_global(quats).affine_inverse().xform(world)
	skeleton.set_bone_pose(root, Transform(Basis(quats[root]), local - offsets[root]))
	return ""


# The global transform of the root's parent (identity without carriers): carriers sit at their
# offsets, turned by their own rotations.
func _carrier_global(quats: Array) -> Transform:
	var global := Transform()
	for k in carriers:
		global = global * Transform(Basis(quats[k]), offsets[k])
	return global


# The largest distance (model units) between a bone's global position in the Skeleton and the
# server's `positions` of the same frame (sent with ?positions=true).
func position_error(positions) -> float:
	if typeof(positions) != TYPE_ARRAY or positions.size() != names.size():
		return INF
	var worst := 0.0
	for j in range(names.size()):
		var want = _vector(positions[j])
		if want == null:
			return INF
		worst = max(worst, global_position(j).distance_to(want))
	return worst


func global_position(j: int) -> Vector3:
	return skeleton.get_bone_global_pose(j).origin


# Bone j's pose rotation as the Skeleton holds it, in the wire's order (w, x, y, z).
func pose_wxyz(j: int) -> Array:
	var q: Quat = skeleton.get_bone_pose(j).basis.get_rotation_quat()
	return [q.w, q.x, q.y, q.z]


func _vector(xyz):
	if typeof(xyz) != TYPE_ARRAY or xyz.size() != 3:
		return null
	for v in xyz:
		if typeof(v) != TYPE_REAL and typeof(v) != TYPE_INT:
			return null
	return Vector3(xyz[0], xyz[1], xyz[2])


func _has_keys(d: Dictionary, keys: Array) -> bool:
	for key in keys:
		if not d.has(key):
			return false
	return true
