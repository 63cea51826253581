"""Prometheus metrics of one app instance (own registry, so several apps can live in one test)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

SOLVE_BUCKETS = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.solve_seconds = Histogram(
            "dpso_solve_seconds", "IK solve time per method and source (rest, teleop)",
            ["method", "source"], buckets=SOLVE_BUCKETS, registry=self.registry)
        self.requests = Counter("dpso_http_requests_total", "HTTP requests by route and status",
                                ["route", "status"], registry=self.registry)
        self.rejected = Counter("dpso_solver_queue_rejected_total",
                                "Solve requests refused with 503 because the queue was full",
                                registry=self.registry)
        self.teleop_samples = Counter("dpso_teleop_samples_total",
                                      "Gamepad samples by outcome (received: handed to the "
                                      "control loop; refused: from an observer)", ["outcome"],
                                      registry=self.registry)
        self.teleop_bad_frames = Counter("dpso_teleop_bad_frames_total",
                                         "Teleop frames answered with an error, by code",
                                         ["code"], registry=self.registry)
        self.active_clients = Gauge("dpso_active_clients", "Connected teleop clients by role",
                                    ["role"], registry=self.registry)
        for role in ("operator", "observer"):
            self.active_clients.labels(role=role).set(0)

    def render(self) -> bytes:
        return generate_latest(self.registry)
