"""The protocol file and its sections, as validated configuration: :mod:`~lab.protocol.protocol`
(``load``, :class:`~lab.protocol.protocol.Protocol`, the rules between the sections),
:mod:`~lab.protocol.config` (the ``controller``, ``sim``, ``rig`` and ``mpc`` sections),
:mod:`~lab.protocol.steps` (the ``steps`` section: the procedure's step configs) and
:mod:`~lab.protocol.protocol_doc` (docs/protocol.md generated from those classes:
``python -m lab.protocol.protocol_doc``).

Configuration only: it imports planners' schema and config classes and no other package of
lab/, and no hardware, physics or solver library (reading a protocol stays light).  The checks
that need the robot model or other files are lab.planning.preflight's.
"""
