"""The Van der Pol oscillator, μ = 1, its position measured: a system declared in a
file of its own, as a user declares theirs (kkl-fdi fit kkl_fdi.examples.van_der_pol:VDP
-o DIR, or this file's path instead of the module).

ẋ₁ = x₂,  ẋ₂ = −x₁ + μ (1 − x₁²) x₂,  y = x₁.

Every trajectory from the box [−2, 2]² ends on one limit cycle (amplitude about 2,
period about 6.66 s).
"""
from kkl_fdi.systems import Declaration

MU = 1.0


def f(x, xp):
    """The vector field on a batch (..., 2); xp is numpy or torch."""
    return xp.stack([x[..., 1], -x[..., 0] + MU * (1 - x[..., 0] ** 2) * x[..., 1]], -1)


VDP = Declaration(f=f, n_x=2, measured=[1], box=(-2.0, 2.0), periodic=False,
                  name="Van der Pol oscillator")
