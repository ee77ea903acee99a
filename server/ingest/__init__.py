"""Telemetry ingest: the storage worker process (decode, seq counting, batch writer) and the relay
of its states to the station (DESIGN §6, §9).
"""
