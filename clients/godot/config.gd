# The client's run settings. Each comes from, in rising priority: the Main node's exported
# values (the editor's Inspector), a TEDI_* environment variable, a --tedi-*=VALUE argument.
#
#   setting      variable          argument            meaning
#   url          TEDI_URL          --tedi-url          the server's base URL, http:// or https://
#   frames       TEDI_FRAMES       --tedi-frames       stop after this many frames (0: endless)
#   timeout_s    TEDI_TIMEOUT_S    --tedi-timeout      fail unless done in this many s (0: never)
#   print_every  TEDI_PRINT_EVERY  --tedi-print-every  print one line per this many frames
#   seed         TEDI_SEED         --tedi-seed         the session's seed (-1: the server picks)
#   pace         TEDI_PACE         --tedi-pace         realtime or fast (docs/protocol.md)
#   check        TEDI_CHECK        --tedi-check        ask for positions, compare the Skeleton's
#   api_key      TEDI_API_KEY      --tedi-api-key      X-API-Key for POST /sessions, if needed
#   action       TEDI_ACTION       --tedi-action       the session's action label ("": none;
#                                                      GET /labels lists a model's)
#   style        TEDI_STYLE        --tedi-style        the session's style label ("": none)
#   steer        TEDI_STEER        --tedi-steer        input actions to hold, joined by +
#                                                      (tedi_right+tedi_run; steer.gd), as if
#                                                      a player held them: from the first frame
#   steer_frames TEDI_STEER_FRAMES --tedi-steer-frames for this many frames, then let go
#   headless     TEDI_HEADLESS     --tedi-headless     quit when done; on by itself in
#                                                      godot3-server (OS name "Server")
#
# Headless runs that set no frame budget or timeout get HEADLESS_FRAMES and HEADLESS_TIMEOUT_S,
# so that a headless run always ends. A bare boolean flag (--tedi-check) means true.
extends Reference

const HEADLESS_FRAMES := 300
const HEADLESS_TIMEOUT_S := 30.0
const PACES := ["realtime", "fast"]
const TRUE_WORDS := ["1", "true", "yes", "on"]
const FALSE_WORDS := ["0", "false", "no", "off"]
const SOURCES := {
	"url": ["TEDI_URL", "--tedi-url"],
	"frames": ["TEDI_FRAMES", "--tedi-frames"],
	"timeout_s": ["TEDI_TIMEOUT_S", "--tedi-timeout"],
	"print_every": ["TEDI_PRINT_EVERY", "--tedi-print-every"],
	"seed": ["TEDI_SEED", "--tedi-seed"],
	"pace": ["TEDI_PACE", "--tedi-pace"],
	"check": ["TEDI_CHECK", "--tedi-check"],
	"api_key": ["TEDI_API_KEY", "--tedi-api-key"],
	"action": ["TEDI_ACTION", "--tedi-action"],
	"style": ["TEDI_STYLE", "--tedi-style"],
	"steer": ["TEDI_STEER", "--tedi-steer"],
	"steer_frames": ["TEDI_STEER_FRAMES", "--tedi-steer-frames"],
	"headless": ["TEDI_HEADLESS", "--tedi-headless"],
}

var values := {}  # setting name -> value, typed like its default


# Settle every setting from `defaults` (one value per SOURCES key), the environment and `args`.
# Returns "" or what is wrong.
func resolve(defaults: Dictionary, args: PoolStringArray, server_build: bool) -> String:
	values = defaults.duplicate()
	values["headless"] = server_build or bool(defaults.get("headless", false))
	var given := {}
	for key in SOURCES:
		var text := OS.get_environment(SOURCES[key][0])
		if text != "":
			var err := _assign(key, text)
			if err != "":
				return "%s: %s" % [SOURCES[key][0], err]
			given[key] = true
	for arg in args:
		if not arg.begins_with("--tedi-"):
			continue
		var key := _key_of_flag(arg.split("=")[0])
		if key == "":
			return "unknown argument %s (known: %s)" % [arg.split("=")[0], _flags()]
		var err := _assign(key, arg.substr(arg.find("=") + 1) if "=" in arg else "true")
		if err != "":
			return "%s: %s" % [SOURCES[key][1], err]
		given[key] = true
	if values["headless"]:
		if not given.has("frames") and values["frames"] == 0:
			values["frames"] = HEADLESS_FRAMES
		if not given.has("timeout_s") and values["timeout_s"] == 0.0:
			values["timeout_s"] = HEADLESS_TIMEOUT_S
	return _check()


func _assign(key: String, text: String) -> String:
	match typeof(values[key]):
		TYPE_INT:
			if not text.is_valid_integer():
				return "expected an integer, got %s" % text
			values[key] = int(text)
		TYPE_REAL:
			if not text.is_valid_float():
				return "expected a number, got %s" % text
			values[key] = float(text)
		TYPE_BOOL:
			if not (text.to_lower() in TRUE_WORDS + FALSE_WORDS):
				return "expected true or false, got %s" % text
			values[key] = text.to_lower() in TRUE_WORDS
		_:
			values[key] = text
	return ""


func _check() -> String:
	if not (values["url"].begins_with("http://") or values["url"].begins_with("https://")):
		return "the server URL must start with http:// or https://, got %s" % values["url"]
	values["url"] = values["url"].rstrip("/")
	if values["frames"] < 0 or values["timeout_s"] < 0.0 or values["print_every"] < 1:
		return "frames and timeout must not be negative, print_every at least 1"
	if values["steer_frames"] < 1:
		return "steer_frames must be at least 1"
	if not (values["pace"] in PACES):
		return "pace must be one of %s, got %s" % [PACES, values["pace"]]
	return ""


func _key_of_flag(flag: String) -> String:
	for key in SOURCES:
		if SOURCES[key][1] == flag:
			return key
	return ""


func _flags() -> String:
	var flags := PoolStringArray()
	for key in SOURCES:
		flags.append(SOURCES[key][1])
	return flags.join(", ")
