"""MCAP logging, reading, crash recovery, import/convert of autopilot logs, replay and ``estimate``.

Public entry points: ``writer.McapLogger``, ``writer.install_signal_finish``, ``reader.read_log``,
``reader.load_topic``, ``reader.load_arrays``, ``recover.recover``, ``tlog.export_tlog``,
``convert.convert_log``, ``replay.replay_log``, ``estimate.estimate_log``.
"""
