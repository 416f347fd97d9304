# TEDi Stream client: fetches GET /skeleton and builds a Skeleton from it, creates a session
# (POST /sessions), reads the session's frames over a WebSocket as JSON and poses the Skeleton
# with each one (README.md); the input map steers the character over the same WebSocket
# (steer.gd). Headless it prints a line per `print_every` frames and, once the frame budget is
# met, a TEDI_GODOT_OK summary, then quits with 0; on any failure it prints TEDI_GODOT_FAIL and
# quits with 1. In a window it draws the bones and follows the character.
extends Spatial

const Config = preload("res://config.gd")
const Rig = preload("res://rig.gd")
const Steer = preload("res://steer.gd")
const PROTOCOL := 1
const CAMERA_OFFSET := Vector3(0, 110, 420)  # cm behind and above the root

export var server_url := "http://127.0.0.1:8000"
export var frame_budget := 0  # stop after this many frames; 0 streams until the server closes
export var timeout_s := 0.0  # fail unless the budget is met in this many seconds; 0: never
export var print_every := 30
export var session_seed := -1  # -1: the server picks one
export(String, "realtime", "fast") var pace := "realtime"
export var check_positions := false  # ask for positions and measure the Skeleton against them
export var action := ""  # the session's action label (GET /labels); "": none
export var style := ""  # the session's style label; "": none

var settings := {}
var rig = Rig.new()
var steer = Steer.new()
var http := HTTPRequest.new()
var ws: WebSocketClient
var session := {}  # the POST /sessions reply: id, token, stream, ...
var next_seq := -1  # the seq the next frame must have; -1 until the hello
var first_seq := -1
var frames := 0
var max_error := 0.0
var started_ms := 0
var stream_ms := 0  # when the WebSocket opened
var close_code := -1
var close_reason := ""
var done := false
var lines: ImmediateGeometry


func _ready() -> void:
	started_ms = OS.get_ticks_msec()
	var config = Config.new()
	var defaults := {
		"url": server_url, "frames": frame_budget, "timeout_s": timeout_s,
		"print_every": print_every, "seed": session_seed, "pace": pace,
		"check": check_positions, "api_key": "", "headless": false, "action": action,
		"style": style, "steer": "", "steer_frames": 60,
	}
	var err: String = config.resolve(defaults, OS.get_cmdline_args(), OS.get_name() == "Server")
	settings = config.values
	add_child(http)
	if err != "":
		_fail(err)
		return
	steer.add_actions()
	for held in _held_actions():
		if not InputMap.has_action(held):
			_fail("--tedi-steer: no input action %s (steer.gd lists them)" % held)
			return
	rig.skeleton.name = "Rig"
	add_child(rig.skeleton)
	if not settings["headless"]:
		_add_scenery()
	_start()


func _process(_delta: float) -> void:
	if ws != null:
		ws.poll()
	if stream_ms > 0 and not done:
		var message = steer.update($Camera.global_transform.basis, OS.get_ticks_msec())
		if typeof(message) == TYPE_DICTIONARY:
			_send(message)
	var elapsed := (OS.get_ticks_msec() - started_ms) / 1000.0
	if not done and settings["timeout_s"] > 0.0 and elapsed > settings["timeout_s"]:
		_fail("timed out after %.1f s with %d frames" % [elapsed, frames])


# -- REST -------------------------------------------------------------------------------------
# The REST steps, one after the other, then the stream.
func _start() -> void:
	_status("GET %s/skeleton" % settings["url"])
	var reply: Dictionary = yield(_request(HTTPClient.METHOD_GET, "/skeleton", null), "completed")
	if reply["error"] != "":
		_fail(reply["error"])
		return
	var err: String = rig.build(reply["body"])
	if err != "":
		_fail(err)
		return
	_report("TEDI_GODOT_SKELETON bones=%d root=%d name=%s carriers=%d" % [
		rig.names.size(), rig.root, rig.names[rig.root], rig.carriers.size()])
	var body := {}
	if settings["seed"] >= 0:
		body["seed"] = settings["seed"]
	for key in ["action", "style"]:  # a conditioned model's labels (docs/protocol.md, "Labels")
		if settings[key] != "":
			body[key] = settings[key]
	reply = yield(_request(HTTPClient.METHOD_POST, "/sessions", body), "completed")
	if reply["error"] != "":
		_fail(reply["error"])
		return
	if typeof(reply["body"]) != TYPE_DICTIONARY or not reply["body"].has("token"):
		_fail("POST /sessions: expected an object with id, token and stream")
		return
	session = reply["body"]
	_report("TEDI_GODOT_SESSION id=%s fps=%s" % [session["id"], session["fps"]])
	reply = yield(_request(HTTPClient.METHOD_GET, "/control", null), "completed")
	if reply["error"] != "":  # a server without live steering: the fallback speeds
		printerr("TEDI_GODOT_WARNING ", reply["error"])
	steer.set_speeds(reply["body"])
	_report("TEDI_GODOT_STEER walk=%.1f run=%.1f" % [steer.walk, steer.run])
	_open_stream()


# One HTTP request; yields {error: "" or what went wrong, code, body: the parsed JSON or null}.
func _request(method: int, path: String, body) -> Dictionary:
	var what := "%s %s" % [_verb(method), path]
	var headers := PoolStringArray(["Accept: application/json"])
	var data := ""
	if body != null:
		headers.append("Content-Type: application/json")
		data = to_json(body)
	if session.has("token"):
		headers.append("Authorization: Bearer %s" % session["token"])
	if settings["api_key"] != "" and path == "/sessions":
		headers.append("X-API-Key: %s" % settings["api_key"])
	var err := http.request(settings["url"] + path, headers, true, method, data)
	if err != OK:
		yield(get_tree(), "idle_frame")  # callers always wait on "completed"
		return _reply("%s: could not send it (error %d)" % [what, err], 0, null)
	var result: Array = yield(http, "request_completed")  # result, code, headers, body
	if result[0] != HTTPRequest.RESULT_SUCCESS:
		var why := "%s: no answer from %s (HTTPRequest result %d)"
		return _reply(why % [what, settings["url"], result[0]], 0, null)
	var text: String = result[3].get_string_from_utf8()
	if result[1] >= 300:
		return _reply("%s: HTTP %d %s" % [what, result[1], text], result[1], null)
	if text == "":
		return _reply("", result[1], null)
	var parsed := JSON.parse(text)
	if parsed.error != OK:
		return _reply("%s: bad JSON: %s" % [what, parsed.error_string], result[1], null)
	return _reply("", result[1], parsed.result)


func _reply(error: String, code: int, body) -> Dictionary:
	return {"error": error, "code": code, "body": body}


func _verb(method: int) -> String:
	match method:
		HTTPClient.METHOD_POST:
			return "POST"
		HTTPClient.METHOD_DELETE:
			return "DELETE"
	return "GET"


# -- the stream -------------------------------------------------------------------------------
func _open_stream() -> void:
	var base: String = settings["url"].replace("https://", "wss://").replace("http://", "ws://")
	var query := "?token=%s&format=json&pace=%s" % [session["token"].http_escape(), settings["pace"]]
	if settings["check"]:
		query += "&positions=true"
	ws = WebSocketClient.new()
	ws.connect("connection_established", self, "_on_open")
	ws.connect("connection_error", self, "_on_error")
	ws.connect("server_close_request", self, "_on_close_request")
	ws.connect("connection_closed", self, "_on_closed")
	ws.connect("data_received", self, "_on_data")
	_status("connecting to %s%s" % [base, session["stream"]])
	var err := ws.connect_to_url(base + session["stream"] + query)
	if err != OK:
		_fail("could not open the WebSocket %s%s (error %d)" % [base, session["stream"], err])


func _on_open(_protocol: String) -> void:
	stream_ms = OS.get_ticks_msec()
	ws.get_peer(1).set_write_mode(WebSocketPeer.WRITE_MODE_TEXT)  # control messages are text


# One control message (steer.gd) on the stream's WebSocket.
func _send(message: Dictionary) -> void:
	var err: int = ws.get_peer(1).put_packet(to_json(message).to_utf8())
	if err != OK:
		printerr("TEDI_GODOT_WARNING could not send a control message (error %d)" % err)
		return
	var v = message["velocity"]
	var velocity: String = "none" if typeof(v) == TYPE_NIL else "%.1f,%.1f" % [v[0], v[1]]
	if settings["headless"]:
		print("TEDI_GODOT_CONTROL seq=%d velocity=%s" % [next_seq - 1, velocity])


func _on_error() -> void:
	_fail("the WebSocket to %s did not connect" % settings["url"])


func _on_close_request(code: int, reason: String) -> void:
	close_code = code
	close_reason = reason


func _on_closed(_clean: bool) -> void:
	if close_code == 1001:  # the session was deleted or expired: nothing left to delete
		session.erase("id")
	var how := "code %d: %s" % [close_code, close_reason] if close_code >= 0 else "no close frame"
	_fail("the server closed the stream after %d frames (%s)" % [frames, how])


func _on_data() -> void:
	var peer := ws.get_peer(1)
	while peer.get_available_packet_count() > 0 and not done:
		var parsed := JSON.parse(peer.get_packet().get_string_from_utf8())
		if parsed.error != OK or typeof(parsed.result) != TYPE_DICTIONARY:
			_fail("a stream message is not a JSON object")
			return
		var message: Dictionary = parsed.result
		match message.get("type"):
			"hello":
				_on_hello(message)
			"frame":
				_on_frame(message)
			"error":  # a control message the server refused; the stream goes on
				var why := "%s refused: %s" % [message.get("for"), message.get("message")]
				printerr("TEDI_GODOT_WARNING ", why)
				_status(why)


func _on_hello(hello: Dictionary) -> void:
	if int(hello.get("protocol", -1)) != PROTOCOL or hello.get("format") != "json":
		_fail("unexpected hello %s (this client speaks protocol %d)" % [hello, PROTOCOL])
		return
	next_seq = int(hello["next_seq"])
	first_seq = next_seq


func _on_frame(frame: Dictionary) -> void:
	var seq := int(frame.get("seq", -1))
	if next_seq < 0:
		_fail("frame %d came before the hello" % seq)
		return
	if seq != next_seq:
		_fail("frame %d came where %d was due (the stream has no gaps)" % [seq, next_seq])
		return
	next_seq += 1
	var err: String = rig.apply(frame)
	if err != "":
		_fail(err)
		return
	frames += 1
	_hold_actions()
	if settings["check"]:
		max_error = max(max_error, rig.position_error(frame.get("positions")))
	if frames == 1 or frames % settings["print_every"] == 0:
		_print_frame(seq, frame)
	if not settings["headless"]:
		_show(seq)
	if frames == settings["frames"]:
		_finish()


# --tedi-steer (a headless run's stand-in for a player): hold its input actions from the first
# frame for steer_frames frames, then let go.
func _hold_actions() -> void:
	for held in _held_actions():
		if frames == 1:
			Input.action_press(held)
		elif frames == 1 + settings["steer_frames"]:
			Input.action_release(held)


func _held_actions() -> PoolStringArray:
	var names: String = settings.get("steer", "")
	return names.split("+", false)


# One line: the root bone's pose rotation and global position as the Skeleton holds them, and
# the last bone's global position; with a conditioned model, the frame's labels too.
func _print_frame(seq: int, frame: Dictionary) -> void:
	var q: Array = rig.pose_wxyz(rig.root)
	var leaf: int = rig.names.size() - 1
	var line := "TEDI_GODOT_FRAME seq=%d bone=%s quat=%s root=%s leaf=%s pos=%s" % [
		seq, rig.names[rig.root], _numbers(q), _numbers(_xyz(rig.global_position(rig.root))),
		rig.names[leaf], _numbers(_xyz(rig.global_position(leaf)))]
	for key in ["action", "style"]:
		if frame.has(key):
			line += " %s=%s" % [key, frame[key] if frame[key] != null else "none"]
	print(line)


# -- the end ----------------------------------------------------------------------------------
func _finish() -> void:
	done = true
	var seconds := (OS.get_ticks_msec() - stream_ms) / 1000.0
	var line := "TEDI_GODOT_OK frames=%d bones=%d seconds=%.3f first_seq=%d last_seq=%d" % [
		frames, rig.names.size(), seconds, first_seq, next_seq - 1]
	if settings["check"]:
		line += " max_error=%.6f" % max_error
	if steer.count > 0:
		line += " controls=%d" % steer.count
	_report(line)
	_end(0)


func _fail(why: String) -> void:
	if done:
		return
	done = true
	printerr("TEDI_GODOT_FAIL ", why)
	_status("failed: %s" % why)
	_end(1)


# Close the stream, delete the session, and quit when headless (or when a budget was met).
func _end(code: int) -> void:
	if ws != null:
		ws.disconnect_from_host(1000, "done")
	if session.has("id"):
		var reply: Dictionary = yield(
			_request(HTTPClient.METHOD_DELETE, "/sessions/%s" % session["id"], null), "completed")
		if reply["error"] != "":
			printerr("TEDI_GODOT_WARNING ", reply["error"])
		session = {}
	if settings.get("headless", true) or code == 0:
		get_tree().quit(code)


# -- in a window ------------------------------------------------------------------------------
func _report(line: String) -> void:
	print(line)
	_status(line)


func _status(text: String) -> void:
	if has_node("Hud/Status"):
		$Hud/Status.text = "TEDi Stream: " + text


# A ground plane and the bone lines; only in a window (godot3-server's dummy renderer has no
# meshes to free at exit, and complains).
func _add_scenery() -> void:
	var ground := MeshInstance.new()
	ground.mesh = PlaneMesh.new()
	ground.mesh.size = Vector2(2000, 2000)
	ground.material_override = _material(Color(0.36, 0.4, 0.44), false)
	add_child(ground)
	lines = ImmediateGeometry.new()
	lines.material_override = _material(Color(1.0, 0.6, 0.15), true)
	add_child(lines)


func _material(color: Color, unshaded: bool) -> SpatialMaterial:
	var material := SpatialMaterial.new()
	material.albedo_color = color
	material.flags_unshaded = unshaded
	return material


# Draw each bone of the body (the root and below) as a line, and keep the camera on the root.
func _show(seq: int) -> void:
	lines.clear()
	lines.begin(Mesh.PRIMITIVE_LINES)
	for j in range(rig.names.size()):
		if rig.body[j] and j != rig.root:
			lines.add_vertex(rig.global_position(rig.parents[j]))
			lines.add_vertex(rig.global_position(j))
	lines.end()
	var target: Vector3 = rig.global_position(rig.root)
	$Camera.translation = $Camera.translation.linear_interpolate(target + CAMERA_OFFSET, 0.1)
	$Camera.look_at(target, Vector3.UP)
	_status("session %s  seq %d  frames %d" % [session.get("id", "?"), seq, frames])


func _xyz(v: Vector3) -> Array:
	return [v.x, v.y, v.z]


func _numbers(values: Array) -> String:
	var parts := PoolStringArray()
	for v in values:
		parts.append("%.5f" % v)
	return parts.join(",")
