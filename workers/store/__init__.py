"""Persistence shared by the HTTP front end and the workers: job records and blobs.

It lives under ``workers/`` because both sides need it and ``workers/`` must never
import ``service/``.
"""
