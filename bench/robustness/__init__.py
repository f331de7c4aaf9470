"""Robustness benches: what the service withstands without a 5xx, a hang or a lost job.

Hostile and careless requests and artifact uploads against a live server, long fuzzes of the
spec pipeline and of the artifact validator, and kill -9 of workers mid-job.
"""
