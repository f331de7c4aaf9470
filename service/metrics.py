"""Prometheus metrics, one registry per app (several apps can live in one test process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

LATENCY_BUCKETS = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


class Metrics:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.requests = Counter(
            "skillmatch_http_requests_total",
            "HTTP requests answered",
            ["method", "route", "status"],
            registry=r,
        )
        self.latency = Histogram(
            "skillmatch_http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.in_flight = Gauge(
            "skillmatch_http_requests_in_flight", "HTTP requests in progress", registry=r
        )
        self.selections = Counter(
            "skillmatch_selections_total", "Selections answered", ["method"], registry=r
        )
        self.matching_seconds = Histogram(
            "skillmatch_matching_duration_seconds",
            "Server-side matching time of one selection",
            ["method"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.cache_hits = Counter(
            "skillmatch_cache_hits_total", "Cache hits", ["cache"], registry=r
        )
        self.cache_misses = Counter(
            "skillmatch_cache_misses_total", "Cache misses", ["cache"], registry=r
        )
        # CPU-bound requests (service.admission): running, waiting, stopped and refused.
        self.cpu_running = Gauge(
            "skillmatch_cpu_requests_running", "Selections/landscapes computing", registry=r
        )
        self.cpu_waiting = Gauge(
            "skillmatch_cpu_requests_waiting",
            "Selections/landscapes waiting for a slot",
            registry=r,
        )
        self.cpu_stopped = Counter(
            "skillmatch_cpu_requests_stopped_total",
            "Selections/landscapes stopped before they finished",
            ["reason"],
            registry=r,
        )
        self.cpu_refused = Counter(
            "skillmatch_cpu_requests_refused_total", "Refused with 429 (queue full)", registry=r
        )
        self.batch_size = Histogram(
            "skillmatch_select_batch_items",
            "Items per batched model or network call across concurrent selections "
            "(trainer.runtime.batching; 1: ran alone), by kind (cem, cic-loss, dads-canonical, imagine)",
            ["kind"],
            buckets=(1, 2, 4, 8, 16, 32, 64),
            registry=r,
        )
        for reason in ("client", "deadline"):
            self.cpu_stopped.labels(reason)
        for cache in ("library", "context", "task", "landscape"):
            self.cache_hits.labels(cache)
            self.cache_misses.labels(cache)

    def hit(self, cache: str) -> None:
        self.cache_hits.labels(cache).inc()

    def miss(self, cache: str) -> None:
        self.cache_misses.labels(cache).inc()
