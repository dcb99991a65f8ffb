"""The lab's protocols, written against the driver Protocols only."""

from .base import Abort, Block, Progress, RecordSink, Session
from .running import RunningTest
from .vibration import VibrationTest

__all__ = ["Abort", "Block", "Progress", "RecordSink", "RunningTest", "Session", "VibrationTest"]
