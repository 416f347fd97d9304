# Live steering from the input map (README.md, "Steering"): the root's wanted ground velocity,
# relative to the camera, as control messages for the stream's WebSocket (docs/protocol.md,
# "Live control").
#
#   tedi_up, tedi_down,       the arrows, W A S D, the left stick and the D-pad: up goes away
#   tedi_left, tedi_right     from the camera on the ground, right to its right; a stick's
#                             tilt scales the speed (walk speed at full tilt)
#   tedi_run                  Shift, joypad A (south) or the right trigger: run speed
#   tedi_release              R, joypad B (east): velocity null, the motion is the model's again
#
# An action the project's Input Map already has is left as it is: a game rebinds them there.
# Policy: nothing is sent until an input steers. A message goes out when the wanted velocity
# changes, at most SEND_HZ times a second while it keeps changing (a held key sends once);
# letting go sends a stop (velocity [0, 0]), and the character stands until a release.
extends Reference

const SEND_HZ := 30.0
const CHANGE := 0.5  # units/s: a smaller change of the wanted velocity is not sent
const DEAD_ZONE := 0.2  # of the stick's tilt
const WALK_SPEED := 120.0  # cm/s, where GET /control names no gaits (a model without them)
const RUN_SPEED := 260.0
const MOVES := ["tedi_left", "tedi_right", "tedi_up", "tedi_down"]

var walk := WALK_SPEED
var run := RUN_SPEED
var engaged := false  # an input has steered since the last release
var wanted = null  # the velocity wanted now, Vector2(x, z); null: the model's own
var sent = null  # the last velocity sent (what the server was told)
var sent_ms := -1000000
var count := 0  # control messages sent


# The default bindings of each action the Input Map lacks.
func add_actions() -> void:
	var keys := {
		"tedi_left": [KEY_LEFT, KEY_A], "tedi_right": [KEY_RIGHT, KEY_D],
		"tedi_up": [KEY_UP, KEY_W], "tedi_down": [KEY_DOWN, KEY_S],
		"tedi_run": [KEY_SHIFT], "tedi_release": [KEY_R],
	}
	var buttons := {
		"tedi_left": [JOY_DPAD_LEFT], "tedi_right": [JOY_DPAD_RIGHT], "tedi_up": [JOY_DPAD_UP],
		"tedi_down": [JOY_DPAD_DOWN], "tedi_run": [JOY_XBOX_A, JOY_R2], "tedi_release": [JOY_XBOX_B],
	}
	var sticks := {  # the left stick: axis, direction
		"tedi_left": [JOY_AXIS_0, -1.0], "tedi_right": [JOY_AXIS_0, 1.0],
		"tedi_up": [JOY_AXIS_1, -1.0], "tedi_down": [JOY_AXIS_1, 1.0],
	}
	for action in keys:
		if InputMap.has_action(action):
			continue
		InputMap.add_action(action, DEAD_ZONE)
		for code in keys[action]:
			var key := InputEventKey.new()
			key.scancode = code
			InputMap.action_add_event(action, key)
		for index in buttons[action]:
			var button := InputEventJoypadButton.new()
			button.button_index = index
			InputMap.action_add_event(action, button)
		if sticks.has(action):
			var motion := InputEventJoypadMotion.new()
			motion.axis = sticks[action][0]
			motion.axis_value = sticks[action][1]
			InputMap.action_add_event(action, motion)


# Walk and run speeds from a GET /control reply (the fallbacks where it has no gaits), under its
# max_speed.
func set_speeds(control) -> void:
	var gaits = control.get("gaits") if typeof(control) == TYPE_DICTIONARY else null
	if typeof(gaits) != TYPE_DICTIONARY:
		gaits = {}
	var limit := INF
	if typeof(control) == TYPE_DICTIONARY and float(control.get("max_speed", 0.0)) > 0.0:
		limit = float(control["max_speed"]) * 0.99
	walk = min(float(gaits.get("walk", WALK_SPEED)), limit)
	run = min(float(gaits.get("run", RUN_SPEED)), limit)


# The input now as Vector2(right, away), length 0..1 (0 inside the dead zone).
func input() -> Vector2:
	var v := Vector2(
		Input.get_action_strength("tedi_right") - Input.get_action_strength("tedi_left"),
		Input.get_action_strength("tedi_up") - Input.get_action_strength("tedi_down"))
	if v.length() > 1.0:
		v = v.normalized()  # two keys at once: a diagonal at full speed
	return v if v.length() > DEAD_ZONE else Vector2()


# Called every frame with the camera's global basis: the control message to send now, or null.
func update(camera: Basis, now_ms: int):
	if Input.is_action_just_pressed("tedi_release"):
		engaged = false
		wanted = null
	var v := input()
	if v != Vector2() and not Input.is_action_pressed("tedi_release"):
		var forward := _ground(-camera.z)
		var right := _ground(camera.x)
		var speed: float = run if Input.is_action_pressed("tedi_run") else walk
		var xz: Vector3 = (right * v.x + forward * v.y) * speed
		wanted = Vector2(stepify(xz.x, 0.1), stepify(xz.z, 0.1))
		engaged = true
	elif engaged:
		wanted = Vector2()
	if not _differ(wanted, sent) or now_ms - sent_ms < 1000.0 / SEND_HZ:
		return null
	sent = wanted
	sent_ms = now_ms
	count += 1
	var velocity = null if typeof(wanted) == TYPE_NIL else [wanted.x, wanted.y]
	return {"type": "control", "velocity": velocity, "facing": null}


# A direction on the ground (y = 0), unit length.
func _ground(v: Vector3) -> Vector3:
	v.y = 0.0
	return v.normalized()


# (Godot 3 refuses == between null and a Vector2: types are compared first.)
func _differ(a, b) -> bool:
	if typeof(a) == TYPE_NIL or typeof(b) == TYPE_NIL:
		return typeof(a) != typeof(b)
	if (a == Vector2()) != (b == Vector2()):
		return true  # a stop is always sent, however slow the last velocity was
	return a.distance_to(b) > CHANGE
