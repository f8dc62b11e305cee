"""Benchmarks and harnesses (figures, not pass/fail): ``quadflock bench nmpc|wbc``.

``nmpc``: the NMPC solvers in SRB closed loops (its own SRB plant); ``wbc``: the WBC closed on
MuJoCo alone; ``gil``: the WBC loop beside the NMPC in one interpreter and across processes.
Wiring like ``ops``: it may import agent and simhost; nothing in agent, simhost or planner
imports it.
"""
