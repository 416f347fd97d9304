"""Prometheus metrics of one server (its own registry, so several can live in one process)."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
)

STEP_BUCKETS = (0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.2, 0.5, 1.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        ProcessCollector(registry=r)  # process_resident_memory_bytes, CPU seconds (Linux)
        self.sessions = Gauge("tedi_sessions", "Live sessions", registry=r)
        self.clients = Gauge("tedi_clients", "Connected WebSocket clients", registry=r)
        self.frames = Counter("tedi_frames_generated", "Frames generated, all sessions", registry=r)
        self.frames_sent = Counter("tedi_frames_sent", "Frames sent to clients", registry=r)
        self.step_seconds = Histogram(
            "tedi_step_seconds",
            "Wall time of one batched forward step",
            buckets=STEP_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "tedi_batch_size", "Streams in one forward step", buckets=BATCH_BUCKETS, registry=r
        )
        self.lookahead = Gauge(
            "tedi_lookahead_frames", "Frames generated ahead of the leading clients", registry=r
        )
        self.client_lag = Gauge(
            "tedi_client_lag_frames", "Frames the furthest-behind client is behind", registry=r
        )
        self.capacity = Gauge(
            "tedi_capacity_sessions",
            "Unlabelled sessions this machine streams in real time alone, per frames per step",
            ["frames_per_step"],
            registry=r,
        )
        self.headroom = Gauge(
            "tedi_capacity_headroom",
            "Share of the capacity free with the live sessions",
            registry=r,
        )
        self.refused = Counter(
            "tedi_sessions_refused", "Sessions refused at capacity (429)", registry=r
        )
        self.sessions_created = Counter("tedi_sessions_created", "Sessions created", registry=r)
        self.sessions_expired = Counter(
            "tedi_sessions_expired", "Sessions closed after their idle TTL", registry=r
        )
        self.slow_clients = Counter(
            "tedi_slow_clients_closed", "Clients closed for falling too far behind", registry=r
        )
        self.sessions_moved = Counter(
            "tedi_sessions_moved", "Sessions handed to another replica (drain.py)", registry=r
        )
        self.label_changes = Counter(
            "tedi_label_changes", "Label or guidance changes accepted (PUT labels)", registry=r
        )
        self.control_messages = Counter(
            "tedi_control_messages", "Live commands received (REST and WebSocket)", registry=r
        )
        self.controls_applied = Counter(
            "tedi_controls_applied", "Live commands applied (a burst counts once)", registry=r
        )
        self.controls_dropped = Counter(
            "tedi_controls_dropped",
            "Live commands replaced by a newer one before they were applied (the newest wins; "
            "TEDI_CONTROL_RATE a second per session at most)",
            registry=r,
        )
        self.rate_limited = Counter(
            "tedi_rest_rate_limited",
            "REST calls refused with 429 for exceeding TEDI_REST_RATE with one session token",
            registry=r,
        )
        self.engine_errors = Counter(
            "tedi_engine_errors", "Engine ticks that raised (see the server log)", registry=r
        )

    def render(self, refresh: Callable[[], None] | None = None) -> bytes:
        if refresh is not None:
            refresh()
        return generate_latest(self.registry)
