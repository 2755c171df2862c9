"""MCAP run logs: the recorder that writes them (:mod:`~lab.logs.recorder`: one file per step
or repetition; its topics and schemas in :mod:`~lab.logs.schemas`), the stream reader that also
reads truncated files (:mod:`~lab.logs.recording`, with :mod:`~lab.logs.protobuf_decode` for the
protobuf-encoded Foxglove topics), the recovery of a crashed run's files
(:mod:`~lab.logs.recovery`) and who may change a run folder (:mod:`~lab.logs.ownership`: unique
creation, the folder's lock).

Imports lab.system only (a stop signal waits while a file is written); the rigs, the runner,
`lab mpc`, the sweeps' figures and the report read and write logs through here.
"""
