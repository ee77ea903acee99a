"""Skyring wire contract (DESIGN §4, docs/wire.md), shared by UAV agents and the ground station."""
