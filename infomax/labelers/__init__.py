"""Labelling sources: synthetic teachers from the true reward (the human page comes later)."""

from infomax.labelers.synthetic import (TEACHERS, TeacherAnswers, TeacherConfig, label,
                                        teacher_preset)

__all__ = ["TEACHERS", "TeacherAnswers", "TeacherConfig", "label", "teacher_preset"]
