"""Onboard side: simulated vehicles, agent hosts, target simulator, swarm orchestration."""
