"""A labelled key frame of a demonstration: what the planner saw and what it asked for."""

from __future__ import annotations

from dataclasses import dataclass

from clapmpc.intent import Intent
from clapmpc.observation import Observation


@dataclass
class KeyFrame:
    """One key frame: the observation a planner was called on, its intent, its memory then.

    Attributes:
        obs: the observation, with the cameras rendered.
        intent: the intent the planner returned (the label).
        memory: step instructions completed before this one.
    """

    obs: Observation
    intent: Intent
    memory: list[str]
