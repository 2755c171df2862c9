"""Identification from recorded runs (`lab identify`): the run folders' MCAP files read into
arrays (:mod:`lab.identify.recorded`), the estimators' inputs taken from them
(:mod:`lab.identify.extract`: slides, contacts, free-space joint motion, commands), the
estimators of :mod:`calibration.identify` run on them (:mod:`lab.identify.identify_runs`),
their residual figures (:mod:`lab.identify.figures`) and a new calibration version
(:mod:`lab.identify.calibration_out`)."""
