"""The lab's protocols, written against the driver Protocols only."""

from .arm import ArmClosedLoop, ArmSequence, ThreePositionController, load_schedule
from .base import Abort, Block, Experiment, ManualSettings, MemorySink, Progress, RecordSink, Session
from .running import RunningTest
from .vibration import VibrationTest

__all__ = ["ArmClosedLoop", "ArmSequence", "ThreePositionController", "load_schedule", "Abort", "Block", "Experiment", "ManualSettings", "MemorySink", "Progress", "RecordSink", "RunningTest", "Session", "VibrationTest"]
