"""Appendix A of the source document: the TA-40 closed forms, as printed.

``PRINTED`` holds every printed scalar as a Python expression in the appendix's own
symbols: ``c1 .. c6``, ``s1 .. s6`` (cosines and sines of theta_1..theta_6) and the
lengths ``a1, a2, a3, d4, d6`` in mm. Labels follow the appendix, 1-based:
``X``, ``Y``, ``Z`` (tool position, mm), ``J(r,c)`` (3x6 Jacobian, mm/rad) and
``Jid(r,c)`` (3x42 identification Jacobian). The strings were produced from the
seed's text by ``scripts/transcribe_appendix_a.py`` (LaTeX ``\\cdot`` became ``*``,
``c_1`` became ``c1``; nothing else changed); a test re-runs that transcription
whenever the seed is at hand.

Five printed entries have one more opening than closing parenthesis (J(2,2), J(3,2),
J(3,5), Jid(2,11), Jid(2,12)): each opens with one parenthesis too many. They are
read with the missing parenthesis closed at the very end, which leaves a single
reading (``_balanced``); this is a repair of the transcription, not of the maths, and
``TRANSCRIPTION_REPAIRS`` lists them.

``CORRECTED`` replaces the entries whose printed mathematics is wrong: each
replacement was derived by hand from the DH model and is checked, like the printed
entries, against Pinocchio by :mod:`ta40_pin.verify`. Entries not in ``CORRECTED``
are used as printed.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from types import CodeType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .dh import DHJoint, DHTable, dh_transforms
from .errors import InputShapeError, NonFiniteError

__all__ = [
    "PRINTED",
    "CORRECTED",
    "TRANSCRIPTION_REPAIRS",
    "LENGTHS_MM",
    "labels",
    "closed_form_entries",
    "tool_position_mm",
    "jacobian",
    "identification_jacobian",
    "recover_twist_angles",
]

LENGTHS_MM = {"a1": 115.0, "a2": 753.0, "a3": 188.0, "d4": 747.0, "d6": 360.0}
"""The lengths printed in Appendix A, mm."""

PRINTED: dict[str, str] = {
    'X': 'd6 * (((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 + (c1 * c2 * s3 + c1 * s2 * c3) * c5) + d4 * (c1 * c2 * s3 + c1 * s2 * c3) + a3 * (c1 * c2 * c3 - c1 * s2 * s3) + a2 * c1 * c2 + a1 * c1',
    'Y': 'd6 * (((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * s5 + (s1 * c2 * s3 + s1 * s2 * c3) * c5) + (s1 * c2 * s3 + s1 * s2 * c3) * d4 + s1 * c2 * a3 * c3 - s1 * s2 * a3 * s3 + s1 * a2 * c2 + a1 * s1',
    'Z': 'd6 * ((s2 * c3 + c2 * s3) * c4 * s5 + (s2 * s3 - c2 * c3) * c5) + d4 * (s2 * s3 - c2 * c3) + a3 * (s2 * c3 + c2 * s3) + a2 * s2',
    'J(1,1)': '(((-s1 * c2 * c3 + s1 * s2 * s3) * c4 + c1 * s4) * s5 - (s1 * c2 * s3 + s1 * s2 * c3) * c5) * d6 + (-s1 * c2 * s3 - s1 * s2 * c3) * d4 - s1 * c2 * a3 * c3 + s1 * s2 * a3 * s3 - s1 * a2 * c2 - a1 * s1',
    'J(1,2)': '((-c1 * c2 * s3 - c1 * s2 * c3) * c4 * s5 - (c1 * s2 * s3 - c1 * c2 * c3) * c5) * d6 + (c1 * c2 * c3 - c1 * s2 * s3) * d4 - c1 * s2 * a3 * c3 - c1 * c2 * a3 * s3 - c1 * a2 * s2',
    'J(1,3)': '(((-c1 * c2 * s3 - c1 * s2 * c3) * c4 * s5 - (c1 * s2 * s3 - c1 * c2 * c3) * c5) * d6 + (c1 * c2 * c3 - c1 * s2 * s3) * d4 - c1 * c2 * a3 * s3 - c1 * s2 * a3 * c3)',
    'J(1,4)': '(- (c1 * c2 * c3 - c1 * s2 * s3) * s4 + s1 * c4) * s5 * d6',
    'J(1,5)': '(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 + (-c1 * c2 * s3 - c1 * s2 * c3) * s5) * d6',
    'J(1,6)': '0',
    'J(2,1)': '(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 - (-c1 * c2 * s3 - c1 * s2 * c3) * c5) * d6 + (c1 * c2 * s3 + c1 * s2 * c3) * d4 + c1 * c2 * a3 * c3 - c1 * s2 * a3 * s3 + c1 * a2 * c2 + a1 * c1',
    'J(2,2)': '(((-s1 * c2 * s3 - s1 * s2 * c3) * c4 * s5 - (-s1 * c2 * c3 + s1 * s2 * s3) * c5) * d6 + (s1 * c2 * c3 - s1 * s2 * s3) * d4 - s1 * s2 * a3 * c3 - s1 * c2 * a3 * s3 - s1 * a2 * s2',
    'J(2,3)': '(((-s1 * c2 * s3 - s1 * s2 * c3) * c4 * s5 - (-s1 * c2 * c3 + s1 * s2 * s3) * c5) * d6 + (s1 * c2 * c3 - s1 * s2 * s3) * d4 - s1 * c2 * a3 * s3 - s1 * s2 * a3 * c3)',
    'J(2,4)': '(- (s1 * c2 * c3 - s1 * s2 * s3) * s4 - c1 * c4) * s5 * d6',
    'J(2,5)': '(((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 + (-s1 * c2 * s3 - s1 * s2 * c3) * s5) * d6',
    'J(2,6)': '0',
    'J(3,1)': '0',
    'J(3,2)': '(((-s2 * s3 + c2 * c3) * c4 * s5 - (-c2 * s3 - s2 * c3) * c5) * d6 + (s2 * c3 + c2 * s3) * d4 + c2 * a3 * c3 - s2 * a3 * s3 + a2 * c2',
    'J(3,3)': '(((-s2 * s3 + c2 * c3) * c4 * s5 - (-c2 * s3 - s2 * c3) * c5) * d6 + (s2 * c3 + c2 * s3) * d4 - s2 * a3 * s3 + c2 * a3 * c3)',
    'J(3,4)': '- (s2 * c3 + c2 * s3) * s4 * s5 * d6',
    'J(3,5)': '(((s2 * c3 + c2 * s3) * c4 * c5 + (-s2 * s3 + c2 * c3) * s5) * d6',
    'J(3,6)': '0',
    'Jid(1,1)': '1',
    'Jid(2,1)': '0',
    'Jid(3,1)': '0',
    'Jid(1,2)': '0',
    'Jid(2,2)': '1',
    'Jid(3,2)': '0',
    'Jid(1,3)': '0',
    'Jid(2,3)': '0',
    'Jid(3,3)': '1',
    'Jid(1,4)': 's2 * a3 * c3 + a2 * s2 + c2 * a3 * s3 + (s2 * s3 - c2 * c3) * d4 + ((s2 * c3 + c2 * s3) * c4 * s5 - (s2 * s3 + c2 * c3) * c5) * d6',
    'Jid(2,4)': '0',
    'Jid(3,4)': 'c1 * s2 * a3 * s3 - a1 * c1 - c1 * a2 * c2 - c1 * c2 * a3 * c3 + (-c1 * c2 * s3 - c1 * s2 * c3) * d4 + (((-c1 * c2 * c3 + c1 * s2 * s3) * c4 - s1 * s4) * s5 - (c1 * c2 * s3 + c1 * s2 * c3) * c5) * d6',
    'Jid(1,5)': '-s1 * c2 * a3 * c3 + s1 * s2 * a3 * s3 - a1 * s1 - s1 * a2 * c2 + (-s1 * c2 * s3 - s1 * s2 * c3) * d4 + (((-s1 * c2 * c3 + s1 * s2 * s3) * c4 + c1 * s4) * s5 - (s1 * c2 * s3 + s1 * s2 * c3) * c5) * d6',
    'Jid(2,5)': 'c1 * c2 * a3 * c3 - c1 * s2 * a3 * s3 + a1 * c1 + c1 * a2 * c2 + (c1 * c2 * s3 + c1 * s2 * c3) * d4 + (((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 + (c1 * c2 * s3 + c1 * s2 * c3) * c5) * d6',
    'Jid(3,5)': '0',
    'Jid(1,6)': '0',
    'Jid(2,6)': '-a2 * s2 - s2 * a3 * c3 - c2 * a3 * s3 + (-s2 * s3 + c2 * c3) * d4 + ((-s2 * c3 - c2 * s3) * c4 * s5 - (s2 * s3 - c2 * c3) * c5) * d6',
    'Jid(3,6)': 'a1 * s1 - s1 * s2 * a3 * s3 + s1 * a2 * c2 + s1 * c2 * a3 * c3 + (s1 * c2 * s3 + s1 * s2 * c3) * d4 + (((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * s5 + (s1 * c2 * s3 + s1 * s2 * c3) * c5) * d6',
    'Jid(1,7)': 'c1',
    'Jid(2,7)': 's1',
    'Jid(3,7)': '0',
    'Jid(1,8)': '0',
    'Jid(2,8)': '0',
    'Jid(3,8)': '1',
    'Jid(1,9)': 's1',
    'Jid(2,9)': '-c1',
    'Jid(3,9)': '0',
    'Jid(1,10)': '-s1 * c2 * a3 * c3 + s1 * s2 * a3 * s3 - s1 * a2 * c2 - (s1 * c2 * s3 + s1 * s2 * c3) * d4 + (((-s1 * c2 * c3 + s1 * s2 * s3) * c4 + c1 * s4) * s5 - (s1 * c2 * s3 + s1 * s2 * c3) * c5) * d6',
    'Jid(2,10)': 'c1 * c2 * a3 * c3 - c1 * s2 * a3 * s3 + c1 * a2 * c2 + (c1 * c2 * s3 + c1 * s2 * c3) * d4 + (((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 + (c1 * c2 * s3 + c1 * s2 * c3) * c5) * d6',
    'Jid(3,10)': '0',
    'Jid(1,11)': '-c1 * s2 * a3 * c3 - c1 * a2 * s2 - c1 * c2 * a3 * s3 + (-c1 * s2 * s3 + c1 * c2 * c3) * d4 + ((-c1 * s2 * c3 - c1 * c2 * s3) * c4 * s5 - (c1 * s2 * s3 - c1 * c2 * c3) * c5) * d6',
    'Jid(2,11)': '-s1 * a2 * s2 - s1 * s2 * a3 * c3 - s1 * c2 * a3 * s3 + (-s1 * s2 * s3 + s1 * c2 * c3) * d4 + (((-s1 * s2 * c3 - s1 * c2 * s3) * c4 * s5 - (s1 * s2 * s3 - s1 * c2 * c3) * c5) * d6',
    'Jid(3,11)': '-s2 * a3 * s3 + a2 * c2 + c2 * a3 * c3 + (c2 * s3 + s2 * c3) * d4 + ((c2 * c3 - s2 * s3) * c4 * s5 + (c2 * s3 + s2 * c3) * c5) * d6',
    'Jid(1,12)': 's1 * s2 * a3 * c3 + s1 * a2 * s2 + s1 * c2 * a3 * s3 + (s1 * s2 * s3 - s1 * c2 * c3) * d4 + ((s1 * s2 * c3 + s1 * c2 * s3) * c4 * s5 - (s1 * s2 * s3 + s1 * c2 * c3) * c5) * d6',
    'Jid(2,12)': '-c1 * a2 * s2 - c1 * s2 * a3 * c3 - c1 * c2 * a3 * s3 + (-c1 * s2 * s3 + c1 * c2 * c3) * d4 + (((-c1 * s2 * c3 - c1 * c2 * s3) * c4 * s5 - (c1 * s2 * s3 - c1 * c2 * c3) * c5) * d6',
    'Jid(3,12)': '-s4 * s5 * d6',
    'Jid(1,13)': 'c1 * c2',
    'Jid(2,13)': 's1 * c2',
    'Jid(3,13)': 's2',
    'Jid(1,14)': '-c1 * s2',
    'Jid(2,14)': '-s1 * s2',
    'Jid(3,14)': 'c2',
    'Jid(1,15)': 's1',
    'Jid(2,15)': '-c1',
    'Jid(3,15)': '0',
    'Jid(1,16)': '-s1 * a3 * c3 - s1 * s3 * d4 + ((-s1 * c3 * c4 + c1 * c2 * s4) * s5 - s1 * s3 * c5) * d6',
    'Jid(2,16)': 'c1 * a3 * c3 + c1 * s3 * d4 + ((c1 * c3 * c4 + s1 * c2 * s4) * s5 + c1 * s3 * c5) * d6',
    'Jid(3,16)': 's2 * s4 * s5 * d6',
    'Jid(1,17)': '-c1 * s2 * a3 * c3 - c1 * c2 * a3 * s3 + (-c1 * s2 * s3 + c1 * c2 * c3) * d4 + ((-c1 * s2 * c3 - c1 * c2 * s3) * c4 * s5 - (c1 * s2 * s3 - c1 * c2 * c3) * c5) * d6',
    'Jid(2,17)': '-s1 * s2 * a3 * c3 - s1 * c2 * a3 * s3 + (-s1 * s2 * s3 + s1 * c2 * c3) * d4 + ((-s1 * s2 * c3 - s1 * c2 * s3) * c4 * s5 - (s1 * s2 * s3 - s1 * c2 * c3) * c5) * d6',
    'Jid(3,17)': '-s2 * a3 * s3 + c2 * a3 * c3 + (c2 * s3 + s2 * c3) * d4 + ((c2 * c3 - s2 * s3) * c4 * s5 + (c2 * s3 + s2 * c3) * c5) * d6',
    'Jid(1,18)': 's1 * a3 * s3 - s1 * c3 * d4 + ((s1 * s3 * c4 + c1 * s2 * s4) * s5 - s1 * c3 * c5) * d6',
    'Jid(2,18)': '-c1 * a3 * s3 + c1 * c3 * d4 + ((-c1 * s3 * c4 + s1 * s2 * s4) * s5 + c1 * c3 * c5) * d6',
    'Jid(3,18)': '-c2 * s4 * s5 * d6',
    'Jid(1,19)': 'c1 * c2 * c3 - c1 * s2 * s3',
    'Jid(2,19)': 's1 * c2 * c3 - s1 * s2 * s3',
    'Jid(3,19)': 's2 * c3 + c2 * s3',
    'Jid(1,20)': 's1',
    'Jid(2,20)': '-c1',
    'Jid(3,20)': '0',
    'Jid(1,21)': 'c1 * c2 * s3 + c1 * s2 * c3',
    'Jid(2,21)': 's1 * c2 * s3 + s1 * s2 * c3',
    'Jid(3,21)': 's2 * s3 - c2 * c3',
    'Jid(1,22)': '(c1 * c2 * c3 - c1 * s2 * s3) * d4 + ((-c1 * c2 * s3 - c1 * s2 * c3) * c4 * s5 + (c1 * c2 * c3 - c1 * s2 * s3) * c5) * d6',
    'Jid(2,22)': '(s1 * c2 * c3 - s1 * s2 * s3) * d4 + ((-s1 * c2 * s3 - s1 * s2 * c3) * c4 * s5 + (s1 * c2 * c3 - s1 * s2 * s3) * c5) * d6',
    'Jid(3,22)': '(s2 * c3 + c2 * s3) * d4 + ((-s2 * s3 + c2 * c3) * c4 * s5 + (s2 * c3 + c2 * s3) * c5) * d6',
    'Jid(1,23)': '(s1 * c4 + (-c1 * c2 * c3 + c1 * s2 * s3) * s4) * s5 * d6',
    'Jid(2,23)': '(-c1 * c4 + (-s1 * c2 * c3 + s1 * s2 * s3) * s4) * s5 * d6',
    'Jid(3,23)': '(-s2 * c3 - c2 * s3) * s4 * s5 * d6',
    'Jid(1,24)': '-s1 * d4 + ((c1 * c2 * s3 + c1 * s2 * c3) * s4 * s5 - s1 * c5) * d6',
    'Jid(2,24)': 'c1 * d4 + ((s1 * c2 * s3 + s1 * s2 * c3) * s4 * s5 + c1 * c5) * d6',
    'Jid(3,24)': '(s2 * s3 - c2 * c3) * s4 * s5 * d6',
    'Jid(1,25)': '(c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4',
    'Jid(2,25)': '(s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4',
    'Jid(3,25)': '(s2 * c3 + c2 * s3) * c4',
    'Jid(1,26)': '-c1 * c2 * s3 - c1 * s2 * c3',
    'Jid(2,26)': '-s1 * c2 * s3 - s1 * s2 * c3',
    'Jid(3,26)': '-s2 * s3 + c2 * c3',
    'Jid(1,27)': '(-c1 * c2 * c3 + c1 * s2 * s3) * s4 + s1 * c4',
    'Jid(2,27)': '(-s1 * c2 * c3 + s1 * s2 * s3) * s4 - c1 * c4',
    'Jid(3,27)': '(-s2 * c3 - c2 * s3) * s4',
    'Jid(1,28)': '((c1 * c2 * c3 - c1 * s2 * s3) * s4 - s1 * c4) * s5 * d6',
    'Jid(2,28)': '((s1 * c2 * c3 - s1 * s2 * s3) * s4 + c1 * c4) * s5 * d6',
    'Jid(3,28)': '(s2 * c3 + c2 * s3) * s4 * s5 * d6',
    'Jid(1,29)': '((-c1 * c2 * s3 - c1 * s2 * c3) * s5 + ((c1 * c2 * c3 - c1 * s2 * s3) * c4 - s1 * s4) * c5) * d6',
    'Jid(2,29)': '((-s1 * c2 * s3 - s1 * s2 * c3) * s5 + ((s1 * c2 * c3 - s1 * s2 * s3) * c4 + c1 * s4) * c5) * d6',
    'Jid(3,29)': '((-s2 * s3 + c2 * c3) * s5 + (s2 * c3 + c2 * s3) * c4 * c5) * d6',
    'Jid(1,30)': '-((-c1 * c2 * c3 + c1 * s2 * s3) * s4 + s1 * c4) * c5 * d6',
    'Jid(2,30)': '-((-s1 * c2 * c3 + s1 * s2 * s3) * s4 - c1 * c4) * c5 * d6',
    'Jid(3,30)': '-(-s2 * c3 - c2 * s3) * s4 * c5 * d6',
    'Jid(1,31)': '((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 - (c1 * c2 * s3 + c1 * s2 * c3) * s5',
    'Jid(2,31)': '((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 - (s1 * c2 * s3 + s1 * s2 * c3) * s5',
    'Jid(3,31)': '(s2 * c3 + c2 * s3) * c4 * c5 + (-s2 * s3 + c2 * c3) * s5',
    'Jid(1,32)': '-(c1 * c2 * c3 - c1 * s2 * s3) * s4 + s1 * c4',
    'Jid(2,32)': '-(s1 * c2 * c3 - s1 * s2 * s3) * s4 - c1 * c4',
    'Jid(3,32)': '-(s2 * c3 + c2 * s3) * s4',
    'Jid(1,33)': '((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 + (c1 * c2 * s3 + c1 * s2 * c3) * c5',
    'Jid(2,33)': '((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * s5 + (s1 * c2 * s3 + s1 * s2 * c3) * c5',
    'Jid(3,33)': '(s2 * c3 + c2 * s3) * c4 * s5 + (s2 * s3 - c2 * c3) * c5',
    'Jid(1,34)': '(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 - (c1 * c2 * s3 + c1 * s2 * c3) * s5) * d6',
    'Jid(2,34)': '(((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 - (s1 * c2 * s3 + s1 * s2 * c3) * s5) * d6',
    'Jid(3,34)': '((s2 * c3 + c2 * s3) * c4 * c5 + (c2 * c3 - s2 * s3) * s5) * d6',
    'Jid(1,35)': '0',
    'Jid(2,35)': '0',
    'Jid(3,35)': '0',
    'Jid(1,36)': '((c1 * c2 * c3 - c1 * s2 * s3) * s4 - s1 * c4) * d6',
    'Jid(2,36)': '((s1 * c2 * c3 - s1 * s2 * s3) * s4 + c1 * c4) * d6',
    'Jid(3,36)': '(s2 * c3 + c2 * s3) * s4 * d6',
    'Jid(1,37)': '(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 - (c1 * c2 * s3 + c1 * s2 * c3) * s5) * c6 + ((-c1 * c2 * c3 - c1 * s2 * s3) * s4 + s1 * c4) * s6',
    'Jid(2,37)': '(((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 - (s1 * c2 * s3 + s1 * s2 * c3) * s5) * c6 + ((-s1 * c2 * c3 - s1 * s2 * s3) * s4 - c1 * c4) * s6',
    'Jid(3,37)': '((s2 * c3 + c2 * s3) * c4 * c5 + (-s2 * s3 + c2 * c3) * s5) * c6 - (s2 * c3 + c2 * s3) * s4 * s6',
    'Jid(1,38)': '-((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 + (c1 * c2 * s3 + c1 * s2 * c3) * s5 + ((-c1 * c2 * c3 - c1 * s2 * s3) * s4 + s1 * c4) * c6',
    'Jid(2,38)': '-((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 + (s1 * c2 * s3 + s1 * s2 * c3) * s5 + ((-s1 * c2 * c3 - s1 * s2 * s3) * s4 - c1 * c4) * c6',
    'Jid(3,38)': '-((s2 * c3 + c2 * s3) * c4 * c5 - (-s2 * s3 + c2 * c3) * s5) * s6 - (s2 * c3 + c2 * s3) * s4 * c6',
    'Jid(1,39)': '((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * s5 + (c1 * c2 * s3 + c1 * s2 * c3) * c5',
    'Jid(2,39)': '((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * s5 + (s1 * c2 * s3 + s1 * s2 * c3) * c5',
    'Jid(3,39)': '(s2 * c3 + c2 * s3) * c4 * s5 + (s2 * s3 - c2 * c3) * c5',
    'Jid(1,40)': '0',
    'Jid(2,40)': '0',
    'Jid(3,40)': '0',
    'Jid(1,41)': '0',
    'Jid(2,41)': '0',
    'Jid(3,41)': '0',
    'Jid(1,42)': '0',
    'Jid(2,42)': '0',
    'Jid(3,42)': '0',
}

CORRECTED: dict[str, str] = {
    # Frame 0, rot_y: row 1 is Z. Printed "- (s2*s3 + c2*c3)*c5": sign slip in both terms.
    "Jid(1,4)": "s2 * a3 * c3 + a2 * s2 + c2 * a3 * s3 + (s2 * s3 - c2 * c3) * d4 + ((s2 * c3 + c2 * s3) * c4 * s5 + (s2 * s3 - c2 * c3) * c5) * d6",
    # Frame 1, rot_x: row 1 is s1*Z. Same slip as Jid(1,4).
    "Jid(1,12)": "s1 * s2 * a3 * c3 + s1 * a2 * s2 + s1 * c2 * a3 * s3 + (s1 * s2 * s3 - s1 * c2 * c3) * d4 + ((s1 * s2 * c3 + s1 * c2 * s3) * c4 * s5 + (s1 * s2 * s3 - s1 * c2 * c3) * c5) * d6",
    # Frame 4, rot_z: d6*(c5*x4 - s5*z3). Printed the s4 term of x4 with the wrong sign.
    "Jid(1,29)": "((-c1 * c2 * s3 - c1 * s2 * c3) * s5 + ((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5) * d6",
    "Jid(2,29)": "((-s1 * c2 * s3 - s1 * s2 * c3) * s5 + ((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5) * d6",
    # Frame 6, trans_x: x6 = c6*x5 + s6*z4. Printed cos(theta2+theta3) as c2*c3 + s2*s3.
    "Jid(1,37)": "(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 - (c1 * c2 * s3 + c1 * s2 * c3) * s5) * c6 + ((-c1 * c2 * c3 + c1 * s2 * s3) * s4 + s1 * c4) * s6",
    "Jid(2,37)": "(((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 - (s1 * c2 * s3 + s1 * s2 * c3) * s5) * c6 + ((-s1 * c2 * c3 + s1 * s2 * s3) * s4 - c1 * c4) * s6",
    # Frame 6, trans_y: y6 = -s6*x5 + c6*z4. Printed lost the factor s6 of the x5 part
    # (rows 1, 2), the same cos(theta2+theta3) slip as Jid(1,37), and in row 3 the sign
    # of the s5 term inside x5.
    "Jid(1,38)": "-(((c1 * c2 * c3 - c1 * s2 * s3) * c4 + s1 * s4) * c5 - (c1 * c2 * s3 + c1 * s2 * c3) * s5) * s6 + ((-c1 * c2 * c3 + c1 * s2 * s3) * s4 + s1 * c4) * c6",
    "Jid(2,38)": "-(((s1 * c2 * c3 - s1 * s2 * s3) * c4 - c1 * s4) * c5 - (s1 * c2 * s3 + s1 * s2 * c3) * s5) * s6 + ((-s1 * c2 * c3 + s1 * s2 * s3) * s4 - c1 * c4) * c6",
    "Jid(3,38)": "-((s2 * c3 + c2 * s3) * c4 * c5 + (-s2 * s3 + c2 * c3) * s5) * s6 - (s2 * c3 + c2 * s3) * s4 * c6",
}
"""Replacements for the printed entries whose mathematics is wrong.

Each was derived by hand from the DH frames (x4, z3, x5, z4 ... written out in the
appendix's symbols) and is checked against Pinocchio by :mod:`ta40_pin.verify`.
"""


def _balanced(expr: str) -> str:
    missing = expr.count("(") - expr.count(")")
    return expr + ")" * missing if missing > 0 else expr


TRANSCRIPTION_REPAIRS = tuple(
    label for label, expr in PRINTED.items() if _balanced(expr) != expr
)


def labels() -> list[str]:
    """Every printed scalar's label, in the appendix's order."""
    return list(PRINTED)


@lru_cache(maxsize=None)
def _compiled(expr: str) -> CodeType:
    return compile(_balanced(expr), "<Appendix A>", "eval")


def _symbols(q_rad: ArrayLike) -> dict[str, object]:
    q = np.asarray(q_rad, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6:
        raise InputShapeError("q_rad", "(N, 6)", q.shape)
    bad = np.argwhere(~np.isfinite(q))
    if bad.size:
        raise NonFiniteError("q_rad", tuple(bad[0]))
    names: dict[str, object] = dict(LENGTHS_MM)
    for i in range(6):
        names[f"c{i + 1}"] = np.cos(q[:, i])
        names[f"s{i + 1}"] = np.sin(q[:, i])
    return names


def closed_form_entries(
    q_rad: ArrayLike, corrected: bool = False, only: list[str] | None = None
) -> dict[str, NDArray[np.float64]]:
    """Entries evaluated at configurations ``q_rad`` (N, 6): label -> (N,) array.

    ``corrected=False`` evaluates the entries as printed; ``True`` uses ``CORRECTED``
    where it has a replacement. ``only`` restricts the evaluation to these labels.
    """
    names = _symbols(q_rad)
    n_conf = np.shape(q_rad)[0]
    table = {**PRINTED, **CORRECTED} if corrected else PRINTED
    out = {}
    for label in only or table:
        expr = table[label]
        value = eval(_compiled(expr), {"__builtins__": {}}, names)  # noqa: S307
        out[label] = np.broadcast_to(np.asarray(value, float), (n_conf,)).copy()
    return out


def _matrix(q_rad: ArrayLike, corrected: bool, prefix: str, n_cols: int) -> NDArray[np.float64]:
    labels = [[f"{prefix}({r},{c})" for c in range(1, n_cols + 1)] for r in (1, 2, 3)]
    entries = closed_form_entries(q_rad, corrected, [lab for row in labels for lab in row])
    return np.stack([np.stack([entries[lab] for lab in row], -1) for row in labels], axis=1)


def tool_position_mm(q_rad: ArrayLike, corrected: bool = False) -> NDArray[np.float64]:
    """Printed X, Y, Z at configurations (N, 6): shape (N, 3), mm."""
    e = closed_form_entries(q_rad, corrected, ["X", "Y", "Z"])
    return np.stack([e["X"], e["Y"], e["Z"]], axis=-1)


def jacobian(q_rad: ArrayLike, corrected: bool = False) -> NDArray[np.float64]:
    """Printed 3x6 Jacobian at configurations (N, 6): shape (N, 3, 6), mm/rad."""
    return _matrix(q_rad, corrected, "J", 6)


def identification_jacobian(q_rad: ArrayLike, corrected: bool = False) -> NDArray[np.float64]:
    """Printed 3x42 identification Jacobian: shape (N, 3, 42); mm/mm and mm/rad."""
    return _matrix(q_rad, corrected, "Jid", 42)


def recover_twist_angles(q_rad: ArrayLike) -> list[tuple[float, ...]]:
    """Twists (alpha1..alpha5) in {0, +-90, 180} deg whose DH table reproduces X, Y, Z.

    The appendix prints only the lengths. With the printed lengths, zero joint offsets
    and alpha6 = 0 (it moves no point on the z5 axis), every combination of twists is
    tried at the configurations ``q_rad`` (N, 6); the ones whose tool position equals
    the printed X, Y, Z to 1e-9 mm are returned. See :mod:`ta40_pin.dh`.
    """
    target = tool_position_mm(q_rad)
    a = (LENGTHS_MM["a1"], LENGTHS_MM["a2"], LENGTHS_MM["a3"], 0.0, 0.0, 0.0)
    d = (0.0, 0.0, 0.0, LENGTHS_MM["d4"], 0.0, LENGTHS_MM["d6"])
    choices = (0.0, math.pi / 2, -math.pi / 2, math.pi)
    matches = []
    for alphas in itertools.product(choices, repeat=5):
        table = DHTable("candidate", tuple(
            DHJoint(f"joint{i + 1}", a[i], (alphas + (0.0,))[i], d[i]) for i in range(6)
        ))
        position = dh_transforms(table, q_rad)[:, 6, :3, 3]
        if np.abs(position - target).max() < 1e-9:
            matches.append(alphas)
    return matches
