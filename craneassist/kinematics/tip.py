"""The tip task of the resolver: the weighted, damped pseudo-inverse of a tip velocity.

For a tip velocity v and articulation weights W, the task's joint velocity is
p = W Jᵀ (J W Jᵀ + λ² I)⁻¹ v. Near a singularity of J W^½ (smallest singular value below
``singular_value``, e.g. the tip on the slew axis) λ² rises smoothly from 0 to
``damping``² as the singular value falls to 0 (Nakamura & Hanafusa); elsewhere λ = 0 and
p is the exact weighted pseudo-inverse. The tip then moves at v_λ = J p, the *target* of
the QP (:mod:`.qp`), which equals v where no damping applies.

Two implementations give the same numbers (to rounding, ~1e-12):

- :class:`PinocchioTip` for any crane: the world Jacobian from Pinocchio and the 3x3
  algebra by cofactors; it also gives J and J q̇ for the QP.
- :class:`ChainTip` for a crane of the usual knuckle-boom layout
  (:class:`~craneassist.kinematics.crane_model.SlewBoomChain`): closed form in the crane's
  own frame, where ``J_L W J_Lᵀ`` splits into the slew's 1x1 block and the boom plane's
  2x2 block; no Pinocchio call. The resolver's first case (q̇ = p) uses it.

Both work in plain Python floats: for 3x4 matrices numpy's per-call cost exceeds the
arithmetic (the resolver runs at every control tick).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from craneassist.kinematics.crane_model import CraneModel, SlewBoomChain

#: The tip task at one configuration, as ``step`` returns it: a plain tuple
#: ``(p, v, damped, v_p, terms)`` (building a named tuple costs more than the arithmetic):
#:
#: - p: weighted (damped) pseudo-inverse of the command [rad/s, rad/s, rad/s, m/s];
#: - v: target tip velocity J p [m/s], world frame: the command itself unless damped;
#: - damped: True where singularity damping changed the command;
#: - v_p: tip velocity of q̇ = p [m/s], world frame (= v to rounding);
#: - terms: the kinematic terms of the configuration, for ``velocity`` and ``jacobian``
#:   (:class:`PinocchioTip`: J; :class:`ChainTip`: ``None``).
TipStep = tuple[list[float], list[float], bool, list[float], Any]


def _damping(sig2: float, sv2: float, damp2: float) -> float:
    """λ² for the smallest squared singular value ``sig2`` (threshold ``sv2``, top ``damp2``)."""
    return damp2 * (1.0 - sig2 / sv2) if sv2 > 0 else 0.0


class ChainTip:
    """The tip task in closed form for a :class:`SlewBoomChain` crane.

    In the crane frame (basis ``e_u``, ``a``, z turned by the slew) the Jacobian ``J_L`` has
    rows ``U: (0, w_U, e_Z, d_U)``, ``A: (p_U, 0, 0, 0)``, ``Z: (0, -w_Z, -e_U, d_Z)`` and
    ``M_L = J_L W J_Lᵀ`` is block diagonal. ``M = R M_L Rᵀ`` with R a rotation, so the
    pseudo-inverse, the singular values and the damping are those of the world frame.

    Args:
        chain: The crane's closed-form kinematics.
        singular_value: Smallest singular value of J W^½ below which damping starts [m/rad].
        damping: λ at an exact singularity [m/rad].
    """

    def __init__(self, chain: SlewBoomChain, singular_value: float, damping: float):
        self.chain = chain
        self.step = self._bind(chain, singular_value * singular_value, damping * damping)

    def jacobian_rows(self, q: list[float]) -> list[list[float]]:
        """J at joint positions ``q``, world frame, as rows (3, 4) [m/rad, m/m]: the terms
        :meth:`PinocchioTip.velocity` and :meth:`PinocchioTip.jacobian` take."""
        c = self.chain
        pU, wU, wZ, eU, eZ, dU, dZ = c.local(q[1], q[2], q[3])
        gux, guy = c.basis(q[0])
        return [
            [-pU * guy, wU * gux, eZ * gux, dU * gux],
            [pU * gux, wU * guy, eZ * guy, dU * guy],
            [0.0, -wZ, -eU, dZ],
        ]

    @staticmethod
    def _bind(c: SlewBoomChain, sv2: float, damp2: float) -> Callable[..., TipStep]:
        """``step`` with the chain's constants bound (the resolver calls it at every tick)."""
        U2, U3, Z3, Ub, Zb, Ud, Zd, (eux, euy) = c.U2, c.U3, c.Z3, c.Ub, c.Zb, c.Ud, c.Zd, c.eu
        cos, sin, sqrt = math.cos, math.sin, math.sqrt

        def step(q: list[float], w: list[float], v: list[float]) -> TipStep:
            """The task for joint positions ``q`` [rad, m], weights ``w`` and command ``v``
            [m/s]."""
            x0, x1, x2, x3 = q
            v0, v1, v2 = v
            w0, w1, w2, w3 = w
            # J_L (SlewBoomChain.local and .basis) and v in the crane frame (U, A, Z).
            cb, sb = cos(x1), sin(x1)
            x12 = x1 + x2
            c, s = cos(x12), sin(x12)
            r3U = cb * U3 + sb * Z3
            r3Z = cb * Z3 - sb * U3
            dU = c * Ud + s * Zd
            dZ = c * Zd - s * Ud
            eU = c * Ub + s * Zb + x3 * dU
            eZ = c * Zb - s * Ub + x3 * dZ
            wU = r3Z + eZ
            wZ = r3U + eU
            pU = U2 + wZ
            ca, sa = cos(x0), sin(x0)
            gux, guy = ca * eux - sa * euy, sa * eux + ca * euy
            vU, vA = v0 * gux + v1 * guy, v1 * gux - v0 * guy
            # M_L = J_L W J_Lᵀ: the slew's 1x1 block and the boom plane's 2x2 block.
            pw0 = pU * w0
            uw1, uw2, uw3 = wU * w1, eZ * w2, dU * w3
            zw1, zw2, zw3 = wZ * w1, eU * w2, dZ * w3
            mAA = pU * pw0
            mUU = wU * uw1 + eZ * uw2 + dU * uw3
            mZZ = wZ * zw1 + eU * zw2 + dZ * zw3
            mUZ = dZ * uw3 - wZ * uw1 - eU * uw2
            # Damping only below the singular-value threshold (Sylvester's test on M - σ0² I).
            damped = False
            if not (mAA > sv2 and mUU > sv2 and (mUU - sv2) * (mZZ - sv2) - mUZ * mUZ > 0.0):
                d = mUU - mZZ
                big = 0.5 * (mUU + mZZ + sqrt(d * d + 4.0 * mUZ * mUZ))
                small = (mUU * mZZ - mUZ * mUZ) / big if big > 0.0 else 0.0
                lam2 = _damping(max(min(mAA, small), 0.0), sv2, damp2)
                if lam2 > 0.0:
                    damped = True
                    mAA += lam2
                    mUU += lam2
                    mZZ += lam2
            # p = W J_Lᵀ M_L⁻¹ v_L.
            det = mUU * mZZ - mUZ * mUZ
            if det > 0.0 and mAA > 0.0:
                yA = vA / mAA
                yU = (mZZ * vU - mUZ * v2) / det
                yZ = (mUU * v2 - mUZ * vU) / det
                p0 = pw0 * yA
                p1 = uw1 * yU - zw1 * yZ
                p2 = uw2 * yU - zw2 * yZ
                p3 = uw3 * yU + zw3 * yZ
            else:  # J == 0 (cannot happen with a sane URDF) or damping switched off at a singularity
                p0 = p1 = p2 = p3 = 0.0
            if damped:  # the tip velocity the damped pseudo-inverse gives (crane frame)
                vU = wU * p1 + eZ * p2 + dU * p3
                vA = pU * p0
                v2 = dZ * p3 - wZ * p1 - eU * p2
                v = [vU * gux - vA * guy, vU * guy + vA * gux, v2]
                zero = vU == 0.0 and vA == 0.0 and v2 == 0.0
            else:
                zero = v0 == 0.0 and v1 == 0.0 and v2 == 0.0
            if zero:
                p0 = p1 = p2 = p3 = 0.0  # stand still (every limit admits q̇ = 0)
            # J p, in the crane frame and then the world
            tU = wU * p1 + eZ * p2 + dU * p3
            tA = pU * p0
            v_p = [tU * gux - tA * guy, tU * guy + tA * gux, dZ * p3 - wZ * p1 - eU * p2]
            return [p0, p1, p2, p3], v, damped, v_p, None

        return step


class PinocchioTip:
    """The tip task for any crane layout: the world Jacobian from Pinocchio.

    Args:
        crane: The crane model.
        singular_value, damping: As :class:`ChainTip` [m/rad].
    """

    def __init__(self, crane: CraneModel, singular_value: float, damping: float):
        import pinocchio as pin

        model = crane.model
        self._model = model
        self._data = model.createData()
        self._frame = model.getFrameId(crane.roles.tip_frame)
        self._cfj = pin.computeFrameJacobian
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        perm = [model.joints[model.getJointId(j)].idx_q for j in crane.joint_names]
        self._perm = None if perm == [0, 1, 2, 3] else np.array(perm)
        self._qbuf = np.zeros(model.nq)
        self._sv2 = singular_value * singular_value
        self._damp2 = damping * damping

    def _jacobian(self, q: list[float]) -> list[list[float]]:
        if self._perm is None:
            J6 = self._cfj(self._model, self._data, np.array(q), self._frame, self._lwa)
            return J6[:3].tolist()
        self._qbuf[self._perm] = q
        J6 = self._cfj(self._model, self._data, self._qbuf, self._frame, self._lwa)
        return J6[:3, self._perm].tolist()

    def step(self, q: list[float], w: list[float], v: list[float]) -> TipStep:
        """The task for joint positions ``q`` [rad, m], weights ``w`` and command ``v`` [m/s]."""
        J = self._jacobian(q)
        # M = J W Jᵀ (symmetric 3x3).
        a0, a1, a2, a3 = J[0]
        b0, b1, b2, b3 = J[1]
        c0, c1, c2, c3 = J[2]
        w0, w1, w2, w3 = w
        aw0, aw1, aw2, aw3 = a0 * w0, a1 * w1, a2 * w2, a3 * w3
        bw0, bw1, bw2, bw3 = b0 * w0, b1 * w1, b2 * w2, b3 * w3
        cw0, cw1, cw2, cw3 = c0 * w0, c1 * w1, c2 * w2, c3 * w3
        m00 = a0 * aw0 + a1 * aw1 + a2 * aw2 + a3 * aw3
        m01 = b0 * aw0 + b1 * aw1 + b2 * aw2 + b3 * aw3
        m02 = c0 * aw0 + c1 * aw1 + c2 * aw2 + c3 * aw3
        m11 = b0 * bw0 + b1 * bw1 + b2 * bw2 + b3 * bw3
        m12 = c0 * bw0 + c1 * bw1 + c2 * bw2 + c3 * bw3
        m22 = c0 * cw0 + c1 * cw1 + c2 * cw2 + c3 * cw3
        # Damping only below the singular-value threshold: Sylvester's test on M - σ0² I.
        s0 = self._sv2
        d00, d11, d22 = m00 - s0, m11 - s0, m22 - s0
        damped = False
        if not (
            d00 > 0.0
            and d00 * d11 - m01 * m01 > 0.0
            and d00 * (d11 * d22 - m12 * m12)
            - m01 * (m01 * d22 - m12 * m02)
            + m02 * (m01 * m12 - d11 * m02)
            > 0.0
        ):
            M = np.array([[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]])
            lam2 = _damping(max(float(np.linalg.eigvalsh(M)[0]), 0.0), s0, self._damp2)
            if lam2 > 0.0:
                damped = True
                m00 += lam2
                m11 += lam2
                m22 += lam2
        # y = M⁻¹ v by cofactors (M is SPD with smallest eigenvalue >= σ0² or damped).
        k00 = m11 * m22 - m12 * m12
        k01 = m02 * m12 - m01 * m22
        k02 = m01 * m12 - m02 * m11
        k11 = m00 * m22 - m02 * m02
        k12 = m01 * m02 - m00 * m12
        k22 = m00 * m11 - m01 * m01
        det = m00 * k00 + m01 * k01 + m02 * k02
        v0, v1, v2 = v
        if det > 0.0:
            y0 = (k00 * v0 + k01 * v1 + k02 * v2) / det
            y1 = (k01 * v0 + k11 * v1 + k12 * v2) / det
            y2 = (k02 * v0 + k12 * v1 + k22 * v2) / det
        else:  # J == 0 (cannot happen with a sane URDF) or damping switched off at a singularity
            y0 = y1 = y2 = 0.0
        p = [
            aw0 * y0 + bw0 * y1 + cw0 * y2,
            aw1 * y0 + bw1 * y1 + cw1 * y2,
            aw2 * y0 + bw2 * y1 + cw2 * y2,
            aw3 * y0 + bw3 * y1 + cw3 * y2,
        ]
        v_p = [
            a0 * p[0] + a1 * p[1] + a2 * p[2] + a3 * p[3],
            b0 * p[0] + b1 * p[1] + b2 * p[2] + b3 * p[3],
            c0 * p[0] + c1 * p[1] + c2 * p[2] + c3 * p[3],
        ]
        if damped:  # the tip velocity the damped pseudo-inverse gives
            v = v_p
        return p, v, damped, v_p, J

    @staticmethod
    def velocity(terms: Any, qdot: list[float]) -> list[float]:
        """Tip velocity J q̇ [m/s], world frame."""
        x0, x1, x2, x3 = qdot
        return [r[0] * x0 + r[1] * x1 + r[2] * x2 + r[3] * x3 for r in terms]

    @staticmethod
    def jacobian(terms: Any) -> list[list[float]]:
        """J, world frame, shape (3, 4) as rows [m/rad, m/m]."""
        return terms
