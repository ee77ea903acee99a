"""The fleet: which UAVs exist and how well they are heard (registry, bus inbox), and commands to
them with a result per UAV (DESIGN §1, §4, §5).
"""
