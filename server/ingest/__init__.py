"""Telemetry ingest: the station's one source of states (:mod:`~server.ingest.source`), the storage worker
process (:mod:`~server.ingest.worker`: decode, seq counting, batch writer) and the relay of its states to
the station (:mod:`~server.ingest.relay`), seq counting and the live buffer (:mod:`~server.ingest.states`)
(DESIGN §6, §9).
"""
