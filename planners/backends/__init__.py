"""The NLP solver back ends of the planner, behind one interface (base.py: ``solve(x0, p,
lbx, ubx, lbg, ubg, lam_x0, lam_g0) -> SolveResult``): IPOPT and fatrop through CasADi's
nlpsol (nlpsol.py), the structure-exploiting SQP with HPIPM QPs (sqp.py), and the transcribed
NLP with its compiled stage functions that they share (nlp.py).  Imports planners.ocp,
planners.compiled and planners.modes; never the strategy (planners.strategy,
planners.planning) or the problem (planners.problem)."""
