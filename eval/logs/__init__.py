"""Flight logs: every run recorded in DIR/run.mcap (Foxglove's schemas), and read back.

`MissionLog` (writer) is a `TickObserver`; `read_log` and `recompute_metrics` (reader)
rebuild a run from its log alone.
"""

from eval.logs.writer import LOG_FILE, LogConfig, MissionLog

__all__ = ["LOG_FILE", "LogConfig", "MissionLog"]
