"""Discrete-time high-order control barrier functions (paper Sec. II, eqs. 8-12; Sec. III).

Written once for floats, numpy arrays and CasADi symbols alike, so the same function is
unit tested numerically and used symbolically in the NMPC.
"""
from __future__ import annotations


def psi2(h_k, h_k1, h_k2, alpha1, alpha2):
    """Discrete-time HOCBF of relative degree 2 (paper eq. 10, r = 2)."""
    psi1_k = h_k1 - h_k + alpha1 * h_k
    psi1_k1 = h_k2 - h_k1 + alpha1 * h_k1
    return psi1_k1 - psi1_k + alpha2 * psi1_k
