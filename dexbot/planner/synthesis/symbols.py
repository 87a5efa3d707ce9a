"""The symbols of the per-frame NLP: its parameter vector and, per contact, the expressions
every constraint row of that contact shares."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from dexbot.planner.friction import tangent_frame_cs
from dexbot.planner.synthesis.frame_data import ContactSlot
from dexbot.robot.kinematics import HandKinematics


class Parameters:
    """The parameter vector, built block by block (each block a column-major casadi symbol)."""

    def __init__(self) -> None:
        self.syms: list[cs.SX] = []
        self.slices: dict[str, slice] = {}
        self.size = 0

    def add(self, name: str, rows: int, cols: int = 1) -> cs.SX:
        s = cs.SX.sym(name, rows, cols)
        self.syms.append(cs.vec(s))
        self.slices[name] = slice(self.size, self.size + rows * cols)
        self.size += rows * cols
        return s

    def vector(self) -> cs.SX:
        return cs.vertcat(*self.syms)


@dataclass(frozen=True)
class ContactParameters:
    """One contact's parameter blocks (`ContactInput`, world frame unless noted).

    Attributes:
        fhat: the planned force's coordinates in the contact frame at p^{t-1} [N].
        ref: the planner's reference tangent.
        hprev, pprev: h^{t-1} (link frame), p^{t-1} (object frame) [m].
        xhprev, xpprev: their world positions at t−1 [m].
        T: rows (t1, n, t3) of T⁻¹ at p^{t-1} (stored column-major).
        poff: object-frame displacement of p's patch (spring) [m].
    """

    fhat: cs.SX
    ref: cs.SX
    hprev: cs.SX
    pprev: cs.SX
    xhprev: cs.SX
    xpprev: cs.SX
    T: cs.SX
    poff: cs.SX

    @classmethod
    def add(cls, P: Parameters, i: int) -> ContactParameters:
        """Contact i's blocks, added in this order one after the other (`frame_numbers`
        writes them as one slice, from c{i}_fhat to c{i}_poff)."""
        return cls(fhat=P.add(f"c{i}_fhat", 3), ref=P.add(f"c{i}_ref", 3),
                   hprev=P.add(f"c{i}_hprev", 3), pprev=P.add(f"c{i}_pprev", 3),
                   xhprev=P.add(f"c{i}_xhprev", 3), xpprev=P.add(f"c{i}_xpprev", 3),
                   T=P.add(f"c{i}_T", 3, 3), poff=P.add(f"c{i}_poff", 3))


@dataclass(frozen=True)
class ContactTerms:
    """The expressions of one contact that its rows share.

    Attributes:
        slot: the contact's structure; kin: its hand's kinematics.
        H, q: its hand's base pose and joint angles; R, o: its object's pose.
        h, p: the contact point variables (link frame, object frame) [m].
        par: the contact's parameters.
        x_h: E(q)h, world [m]; x_p: E(s)(p + δ), world [m].
        n_obj: the object's outward normal at p, world.
        force: B(p)λ, the planned force rotated with the normal at p, on the object [N].
        slack: the elastic slack of its Eq. 7 rows, or None.
    """

    slot: ContactSlot
    kin: HandKinematics
    H: cs.SX
    q: cs.SX
    R: cs.SX
    o: cs.SX
    h: cs.SX
    p: cs.SX
    par: ContactParameters
    x_h: cs.SX
    x_p: cs.SX
    n_obj: cs.SX
    force: cs.SX
    slack: cs.SX | None

    @classmethod
    def build(cls, slot: ContactSlot, kin: HandKinematics, H: cs.SX, q: cs.SX, R: cs.SX,
              o: cs.SX, h: cs.SX, p: cs.SX, par: ContactParameters, slack: cs.SX | None
              ) -> ContactTerms:
        x_h = kin.point_position(slot.link)(H, q, h)
        x_p = cs.mtimes(R, p + par.poff) + o
        # B_i(p_i) λ_i: the planned force coordinates in the frame at p.
        n_obj = cs.mtimes(R, slot.object_patch.normal(p))
        nf, t1f, t2f = tangent_frame_cs(-n_obj, par.ref)
        force = nf * par.fhat[0] + t1f * par.fhat[1] + t2f * par.fhat[2]
        return cls(slot, kin, H, q, R, o, h, p, par, x_h, x_p, n_obj, force, slack)

    def joint_torque(self) -> cs.SX:
        """J(q, h)ᵀ f, by reverse-mode differentiation of E(q)h·f (no 3×n Jacobian formed)."""
        return cs.jtimes(self.x_h, self.q, self.force, True)
