from __future__ import annotations

import numpy as np
import torch

from tedi_core.data.contacts import foot_contacts
from tedi_core.data.skeleton import Skeleton


def legs(scale: float) -> Skeleton:
    names = ("Hips", "Foot_L", "Toes_L", "Foot_R", "Toes_R")
    offsets = np.array([[0, 0, 0], [10, -90, 0], [0, -8, 12], [-10, -90, 0], [0, -8, 12]]) * scale
    return Skeleton(names, (-1, 0, 1, 0, 3), offsets.astype(np.float64), (None,) * 5, 0)


def walking_positions(scale: float, n: int = 60) -> torch.Tensor:
    """Left foot planted for the first half then swinging; right foot always swinging high."""
    pos = torch.zeros(n, 5, 3, dtype=torch.float64)
    t = torch.arange(n, dtype=torch.float64) / 30
    pos[:, 1, 1] = 8.0
    pos[:, 2, 1] = 0.5
    swing = t >= 1.0
    pos[swing, 1, 2] = (t[swing] - 1.0) * 150  # 150 cm/s forward
    pos[swing, 2, 2] = (t[swing] - 1.0) * 150
    pos[swing, 1:3, 1] += 20.0
    pos[:, 3, 1], pos[:, 4, 1] = 30.0, 25.0
    pos[:, 3, 2] = t * 150
    pos[:, 4, 2] = t * 150
    return pos * scale


def test_planted_foot_is_in_contact_and_swinging_feet_are_not() -> None:
    contacts = foot_contacts(walking_positions(1.0), legs(1.0), fps=30)
    assert contacts.shape == (60, 4)
    assert torch.all(contacts[2:28, 0:2] == 1)
    assert torch.all(contacts[32:, 0:2] == 0)
    assert torch.all(contacts[:, 2:4] == 0)


def test_contacts_do_not_depend_on_units() -> None:
    cm = foot_contacts(walking_positions(1.0), legs(1.0), fps=30)
    metres = foot_contacts(walking_positions(0.01), legs(0.01), fps=30)
    torch.testing.assert_close(cm, metres)
