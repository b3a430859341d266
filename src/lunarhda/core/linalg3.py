"""Closed-form 3 x 3 symmetric eigen-solver for per-cell plane refits.

Calling LAPACK through ``np.linalg.eigh`` once per cell costs more than the whole
fit at footprint sizes of a few dozen points, so the smallest eigenpair is computed
in closed form: eigenvalues by Smith's trigonometric formula (O. K. Smith, "Eigenvalues
of a symmetric 3 x 3 matrix", Comm. ACM 4(4), 1961), the eigenvector as the longest
cross product of two rows of ``A - lambda I``. The tests check it against
``numpy.linalg.eigh``.
"""
from __future__ import annotations

import math

from ._jit import njit


@njit
def smallest_eigvec_sym3(a00, a01, a02, a11, a12, a22):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3 x 3 matrix.

    Returns
    -------
    (vx, vy, vz, lam, ok)
        ``ok`` is False when the smallest eigenvalue is not simple (points on a line
        or a single point): then the plane through them is undefined.
    """
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    d0 = a00 - q
    d1 = a11 - q
    d2 = a22 - q
    p2 = d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1
    if not p2 > 0.0:
        return 0.0, 0.0, 1.0, q, False
    p = math.sqrt(p2 / 6.0)
    b00 = d0 / p
    b11 = d1 / p
    b22 = d2 / p
    b01 = a01 / p
    b02 = a02 / p
    b12 = a12 / p
    det = (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
           + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, 0.5 * det))
    phi = math.acos(r) / 3.0
    lam = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    m00 = a00 - lam
    m11 = a11 - lam
    m22 = a22 - lam
    # rows of M = A - lam I: (m00, a01, a02), (a01, m11, a12), (a02, a12, m22)
    c0x = a01 * a12 - a02 * m11
    c0y = a02 * a01 - m00 * a12
    c0z = m00 * m11 - a01 * a01
    c1x = a01 * m22 - a02 * a12
    c1y = a02 * a02 - m00 * m22
    c1z = m00 * a12 - a01 * a02
    c2x = m11 * m22 - a12 * a12
    c2y = a12 * a02 - a01 * m22
    c2z = a01 * a12 - m11 * a02
    n0 = c0x * c0x + c0y * c0y + c0z * c0z
    n1 = c1x * c1x + c1y * c1y + c1z * c1z
    n2 = c2x * c2x + c2y * c2y + c2z * c2z
    if n0 >= n1 and n0 >= n2:
        vx, vy, vz, nn = c0x, c0y, c0z, n0
    elif n1 >= n2:
        vx, vy, vz, nn = c1x, c1y, c1z, n1
    else:
        vx, vy, vz, nn = c2x, c2y, c2z, n2
    # the cross products vanish when the two smallest eigenvalues coincide
    scale = p * p
    if not nn > 1e-20 * scale * scale:
        return 0.0, 0.0, 1.0, lam, False
    inv = 1.0 / math.sqrt(nn)
    return vx * inv, vy * inv, vz * inv, lam, True


@njit
def plane_eigvec_sym3(a00, a01, a02, a11, a12, a22):
    """``smallest_eigvec_sym3`` for the well-separated case, without trigonometry.

    A plane fit's covariance has one small eigenvalue (noise and curvature) and two
    large ones (the window's extent). The adjugate ``adj(A) = det(A) A^-1`` (no
    division, fine when ``A`` is singular) has the wanted eigenvector as its dominant
    one, with ratio ``rho = lam0 / lam1``; squaring it three times (normalised) takes
    that ratio to ``rho^8``, below 1e-16 for ``rho <= 0.01``, i.e. for any window whose
    RMS residual is under a tenth of its extent. Otherwise (nearly repeated
    eigenvalues, line-like data) Smith's closed form is used. Same return values as
    ``smallest_eigvec_sym3``, about 2x faster on plane fits.
    """
    c00 = a11 * a22 - a12 * a12
    c11 = a00 * a22 - a02 * a02
    c22 = a00 * a11 - a01 * a01
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c12 = a01 * a02 - a00 * a12
    for _ in range(3):
        t = c00 + c11 + c22
        if not (t > 0.0 and math.isfinite(t)):
            return smallest_eigvec_sym3(a00, a01, a02, a11, a12, a22)
        inv = 1.0 / t
        c00 *= inv
        c01 *= inv
        c02 *= inv
        c11 *= inv
        c12 *= inv
        c22 *= inv
        n00 = c00 * c00 + c01 * c01 + c02 * c02
        n01 = c00 * c01 + c01 * c11 + c02 * c12
        n02 = c00 * c02 + c01 * c12 + c02 * c22
        n11 = c01 * c01 + c11 * c11 + c12 * c12
        n12 = c01 * c02 + c11 * c12 + c12 * c22
        n22 = c02 * c02 + c12 * c12 + c22 * c22
        c00, c01, c02, c11, c12, c22 = n00, n01, n02, n11, n12, n22
    # now close to v v^T: its column with the largest diagonal is along v
    if c22 >= c00 and c22 >= c11:
        vx, vy, vz = c02, c12, c22
    elif c11 >= c00:
        vx, vy, vz = c01, c11, c12
    else:
        vx, vy, vz = c00, c01, c02
    nn = vx * vx + vy * vy + vz * vz
    if not (nn > 0.0 and math.isfinite(nn)):
        return smallest_eigvec_sym3(a00, a01, a02, a11, a12, a22)
    inv = 1.0 / math.sqrt(nn)
    vx *= inv
    vy *= inv
    vz *= inv
    lam = (vx * (a00 * vx + a01 * vy + a02 * vz) + vy * (a01 * vx + a11 * vy + a12 * vz)
           + vz * (a02 * vx + a12 * vy + a22 * vz))
    s12 = a00 + a11 + a22 - lam                 # lam1 + lam2
    p12 = (a11 * a22 - a12 * a12 + a00 * a22 - a02 * a02 + a00 * a11 - a01 * a01
           - lam * s12)                          # lam1 * lam2
    lam1 = 0.5 * (s12 - math.sqrt(max(s12 * s12 - 4.0 * p12, 0.0)))
    if not (lam1 > 0.0 and max(lam, 0.0) <= 0.01 * lam1):
        return smallest_eigvec_sym3(a00, a01, a02, a11, a12, a22)
    return vx, vy, vz, lam, True
