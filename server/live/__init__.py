"""Live mission metrics, convergence detection and alerts from telemetry: pure logic (DESIGN §1)."""
