"""Benchmarks and harnesses (figures, not pass/fail): ``quadflock bench nmpc|lateral|wbc``.

``nmpc``: the NMPC solvers in SRB closed loops (its own SRB plant); ``lateral``: the A1 commanded
sideways in MuJoCo (in-process episodes) until it falls; ``wbc``: the WBC closed on
MuJoCo alone; ``gil``: the WBC loop beside the NMPC in one interpreter and across processes.
Wiring like ``ops``: it may import agent, simhost and ops' in-process runner (``lateral``);
nothing in agent, simhost or planner imports it.
"""
