"""How the planner strings NLP solves together: the relaxation homotopy (homotopy.py) and
the contact-mode re-solves (branch.py).  Uses planners.backends and planners.modes; the
multi-start over initial guesses with the physics check is planners.planning, which uses
these.  Nothing here names a task, and nothing here is imported by planners.problem or by
the back ends."""
