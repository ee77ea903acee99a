"""Missions and the formation manager: assignment, re-plan, persistence, the manager's thread
(DESIGN §1, §3, §7; CONTROL_SPEC §9).
"""
