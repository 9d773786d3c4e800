"""Closed-form starts for constrained motion (Sec. 4.2 and 4.3); filled in below."""

from __future__ import annotations


def closed_form_start(model, world, pixels):
    return None
