"""Temporary test double of ``protocol.contacts`` (owned by another module): the two functions messages use.

It stores cells as JSON, so tests of the message and frame layers do not depend on the real codec.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np


def _encode(cells: np.ndarray, shape: tuple[int, int]) -> bytes:
    return json.dumps({"shape": list(shape), "cells": np.asarray(cells).tolist()}).encode()


def _decode(blob: bytes) -> tuple[np.ndarray, tuple[int, int]]:
    d = json.loads(blob)
    return np.asarray(d["cells"], dtype=np.int64).reshape(-1, 2), tuple(d["shape"])


CONTACTS_DOUBLE = SimpleNamespace(encode_contacts=_encode, decode_contacts=_decode)
