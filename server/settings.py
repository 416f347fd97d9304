"""Every server setting, read from TEDI_* environment variables (pydantic-settings).

The README's table of settings is this class: keep the two in step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TEDI_", extra="ignore")

    host: str = Field("127.0.0.1", description="address tedi-serve listens on")
    port: int = Field(8000, ge=0, le=65535, description="port tedi-serve listens on (0: any free)")
    model: str | None = Field(None, description="checkpoint file; unset: the bundled default")
    device: str = Field(
        "auto",
        validate_default=True,
        description="torch device of the engine: auto (cuda if available, else cpu), cpu, "
        "cuda, cuda:1, ...",
    )
    threads: int = Field(
        0,
        ge=0,
        description="CPU threads of the network: 0 (auto) gives ONNX Runtime every core this "
        "process may use and torch one (torch's threads crowd out the event loop; ONNX "
        "Runtime's do not, docs/reliability.md); N gives both N",
    )
    clips_dir: str | None = Field(
        None, description="extra folder of BVH clips offered by name as primers and guides"
    )
    api_key: SecretStr | None = Field(
        None,
        description="if set, POST /sessions needs it in the X-API-Key header (a secret: "
        "printed and dumped as **********)",
    )
    replica: str | None = Field(
        None,
        pattern=r"^[a-z0-9]{1,16}$",
        description="this replica's tag behind a load balancer: session ids start with "
        "'<tag>-' and unknown sessions' WebSocket handshakes get HTTP 404 (docs/deploy.md)",
    )
    admin_key: SecretStr | None = Field(
        None,
        description="if set, enables the admin routes (drain, adopt) with it in the "
        "X-Admin-Key header (a secret, as TEDI_API_KEY)",
    )
    max_sessions: int = Field(
        64, ge=1, description="live sessions at most (429 beyond), whatever the capacity"
    )
    max_batch: int = Field(64, ge=1, description="streams in one forward pass at most")
    capacity_budget: float = Field(
        0.8,
        ge=0,
        le=1,
        description="admit a session only while the engine's measured step and decoding times "
        "(calibrated at start-up, kept current) say every session still streams in real time "
        "with the engine and decoder busy at most this share of each second (429 beyond; "
        "0: no such check, only TEDI_MAX_SESSIONS)",
    )
    session_ttl_s: float = Field(
        600.0, gt=0, description="a session with no client and no request for this long expires"
    )
    lookahead_frames: int = Field(
        8, ge=1, description="frames generated ahead of each client's position to absorb jitter"
    )
    history_s: float = Field(
        20.0, gt=0, description="seconds of recent frames each session keeps for reconnection"
    )
    max_lag_s: float = Field(
        10.0,
        gt=0,
        description="a client further behind the session's newest frame than this is closed "
        "(close code 4008); must not exceed history_s",
    )
    state_dir: Path | None = Field(
        None,
        description="if set, every live session's snapshot is kept in this folder (written at "
        "most once a second) and a replica sharing it continues the sessions of one that died "
        "(docs/reliability.md, 'Crash recovery')",
    )
    precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto",
        description="the network's arithmetic: auto is bfloat16 where the CPU has bfloat16 "
        "units (AVX-512 BF16, AMX) and float32 elsewhere; bfloat16 without them is far slower "
        "(`tedi-bench sampler` tells; README), and its streams are no longer bit-identical "
        "across batches",
    )
    backend: Literal["auto", "onnx", "torch"] = Field(
        "auto",
        description="what runs the network's streaming passes: onnx (ONNX Runtime: faster on "
        "a CPU, and the pass holds no GIL, so the event loop and the decoder thread do not "
        "stall the engine), torch (eager), or auto: onnx for float32 on a CPU, torch otherwise",
    )
    warmup_steps: int = Field(
        4, ge=1, description="forward passes that lower a new session's buffer to the staircase"
    )
    warm_pool: int = Field(
        8,
        ge=0,
        le=256,
        description="streams per frames-per-step kept warmed to the staircase while the engine "
        "is idle: a session created with no seed or primer takes one (its labels put on at "
        "once) and gets its first frame a step later (0: off)",
    )
    max_upload_bytes: int = Field(
        4 * 1024 * 1024, ge=1024, description="largest request body (413 beyond)"
    )
    body_timeout_s: float = Field(
        30.0, gt=0, description="a request body must arrive within this many seconds (408 beyond)"
    )
    origins: str = Field(
        "localhost",
        description="browser origins allowed to call the API (CORS) and open streams, "
        "comma-separated (http://game.example:8080); 'localhost': any port of localhost, "
        "127.0.0.1 and [::1]; '*': any; the server's own origin is always allowed",
    )
    max_guide_frames: int = Field(900, ge=1, description="longest guide clip, in frames")
    max_guides: int = Field(32, ge=1, description="pending guides per session at most")
    max_primer_frames: int = Field(
        9000, ge=1, description="longest primer, in frames after resampling"
    )
    max_message_bytes: int = Field(
        64 * 1024,
        ge=1024,
        description="largest WebSocket message a client may send (1009 beyond; uvicorn's own "
        "ws_max_size is this plus 4 KiB, so that it never buffers a larger one)",
    )
    max_clients_per_session: int = Field(8, ge=1, description="WebSocket watchers per session")
    control_rate: float = Field(
        60.0,
        gt=0,
        description="live commands applied per session per second at most, REST and WebSocket "
        "together; more are coalesced, the newest wins (docs/protocol.md, 'Live control')",
    )
    rest_rate: float = Field(
        120.0,
        ge=0,
        description="REST calls per session token per second, sustained (429 with Retry-After "
        "beyond; 0: no limit)",
    )
    rest_burst: int = Field(
        240, ge=1, description="REST calls a session token may make at once, above rest_rate"
    )
    foot_lock: bool = Field(
        True,
        description="keep planted feet in place (contact-driven leg IK, "
        "tedi_core.sampling.footlock)",
    )

    @field_validator("device")
    @classmethod
    def _resolve_device(cls, value: str) -> str:
        """`auto` becomes cuda where torch sees a GPU, else cpu; any other value is kept."""
        if value != "auto":
            return value
        import torch  # here, not at import: settings stay cheap to build for --help

        return "cuda" if torch.cuda.is_available() else "cpu"
