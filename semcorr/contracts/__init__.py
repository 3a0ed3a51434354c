"""One contract per plugin kind. A plugin registered under a kind's entry-point group must be a class
(or factory) whose instances satisfy that kind's contract; :mod:`semcorr.registry` checks this when the
plugin is created and names the plugin and the broken rule when it does not."""

from semcorr.contracts.backbone import Backbone
from semcorr.contracts.base import Contract
from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.contracts.part_matcher import PartMatcher
from semcorr.contracts.roi_estimator import RoIEstimator
from semcorr.contracts.task import Task, TaskResult
from semcorr.contracts.tracker import Tracker

__all__ = [
    "Backbone",
    "Contract",
    "CrossPoseModel",
    "CrossPoseOutput",
    "PartMatcher",
    "RoIEstimator",
    "Task",
    "TaskResult",
    "Tracker",
]
