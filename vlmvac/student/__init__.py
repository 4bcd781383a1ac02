"""The built-in student detector: small, CPU-friendly, calibrated, fine-tuned warm each night."""

from vlmvac.student.builtin import BuiltinStudent
from vlmvac.student.train import TrainStats

__all__ = ["BuiltinStudent", "TrainStats"]
