"""Test-suite defaults: the tests that start routers, stations and agents by hand run the bus
unauthenticated (``SKYRING_ZENOH_AUTH=false``, the explicit opt-out; docs/operations.md, bus
security). ``skyring swarm`` / :class:`uav_agent.swarm.Swarm` and ``skyring demo`` ignore it and
authenticate; tests/integration/security/ checks the authenticated bus itself."""

import os

os.environ.setdefault("SKYRING_ZENOH_AUTH", "false")
