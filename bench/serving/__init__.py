"""Serving benches: what the service costs per request and under load.

/select latency and throughput (dynamic batching on and off, per metric), what batching can
share in process, cold starts of new library versions (service and CLI), how well the cost
model predicts a selection's time, and the web pages' render times.
"""
