"""Fixed-point acceleration for the staggered coupling (one concept: x = H(x)).

Each time step of the staggered solver is a fixed-point problem on the
interface field x (the thickness stretch φ at the cells): H(x) solves the
species with φ = x, then the mechanics with the new W and K_r, and returns
the new φ.  The residual is r = H(x) − x.

``gauss-seidel``
    x ← H(x).
``aitken``
    x ← x + ω_k r_k with Aitken's dynamic relaxation
    ω_k = −ω_{k−1} r_{k−1}·(r_k − r_{k−1}) / |r_k − r_{k−1}|², ω_0 = ``omega0``.
``anderson``
    Anderson mixing / IQN-ILS (Degroote et al. 2009; preCICE): with the
    differences ΔR = [r_{i+1} − r_i], ΔH = [H_{i+1} − H_i] of the last m sweeps,
    γ = argmin |r_k − ΔR γ|₂ (least squares), x ← H(x_k) − ΔH γ.
    History is kept within one time step (``anderson``), or, with
    ``anderson-reuse``, the difference columns of the last 3 time steps
    are kept as well (IQN-ILS with reuse, Degroote et al. 2010; preCICE's
    ``reused-time-windows``): the interface Jacobian changes little from
    one step to the next, so even the first sweep of a step is a secant
    update.

Every accelerator has ``reset()`` (called at the start of each time step),
``update(x, hx)``, and ``state()`` / ``set_state()``: the arrays that carry
over from one time step to the next (empty except for ``anderson-reuse``),
for checkpoints.
"""
from __future__ import annotations

import numpy as np

__all__ = ["GaussSeidel", "Aitken", "Anderson", "make_accelerator"]


class GaussSeidel:
    name = "gauss-seidel"

    def reset(self):
        pass

    def update(self, x, hx):
        return hx.copy()

    def state(self) -> dict:
        return {}

    def set_state(self, state):
        pass


class Aitken:
    name = "aitken"

    def __init__(self, omega0=0.5, omega_max=1.0):
        self.omega0 = omega0
        self.omega_max = omega_max
        self.reset()

    def reset(self):
        self.omega = self.omega0
        self.r_prev = None

    def update(self, x, hx):
        r = hx - x
        if self.r_prev is not None:
            d = r - self.r_prev
            dd = float(d @ d)
            if dd > 0:
                self.omega = float(np.clip(-self.omega * float(self.r_prev @ d) / dd, -self.omega_max,
                                           self.omega_max))
        self.r_prev = r
        return x + self.omega * r

    def state(self) -> dict:
        """Nothing carries over: :meth:`reset` starts every step afresh."""
        return {}

    def set_state(self, state):
        pass


class Anderson:
    name = "anderson"

    def __init__(self, depth=6, first_relaxation=1.0, reuse=0):
        self.depth = depth
        self.first_relaxation = first_relaxation
        self.reuse = int(reuse)
        self.previous = []      # difference columns (ΔR, ΔH) of the last `reuse` steps, newest first
        self.R = []
        self.H = []

    def reset(self):
        if self.reuse > 0 and len(self.R) > 1:
            dR, dH = self._differences()
            if self.previous and self.previous[0][0].shape[0] != dR.shape[0]:
                self.previous = []
            self.previous = ([(dR, dH)] + self.previous)[:self.reuse]
        self.R = []
        self.H = []

    def _differences(self):
        dR = np.column_stack([self.R[i + 1] - self.R[i] for i in range(len(self.R) - 1)])
        dH = np.column_stack([self.H[i + 1] - self.H[i] for i in range(len(self.H) - 1)])
        return dR, dH

    def update(self, x, hx):
        r = hx - x
        self.R.append(r)
        self.H.append(hx.copy())
        if len(self.R) > self.depth + 1:
            self.R.pop(0)
            self.H.pop(0)
        blocks = ([self._differences()] if len(self.R) > 1 else []) + list(self.previous)
        if not blocks:
            return x + self.first_relaxation * r
        dR = np.hstack([b[0] for b in blocks])
        dH = np.hstack([b[1] for b in blocks])
        gamma, *_ = np.linalg.lstsq(dR, r, rcond=1e-12)
        return hx - dH @ gamma

    def state(self) -> dict:
        """With reuse: the kept difference columns and the last step's residuals and values
        (the next :meth:`reset` keeps their differences); empty without reuse."""
        if self.reuse <= 0:
            return {}
        out = {"count": np.int64(len(self.previous))}
        for i, (dR, dH) in enumerate(self.previous):
            out[f"dR{i}"], out[f"dH{i}"] = dR.copy(), dH.copy()
        if self.R:
            out["R"], out["H"] = np.array(self.R), np.array(self.H)
        return out

    def set_state(self, state):
        if self.reuse <= 0:
            return
        count = int(state.get("count", 0))
        self.previous = [(np.array(state[f"dR{i}"], dtype=float), np.array(state[f"dH{i}"], dtype=float))
                         for i in range(count)]
        self.R = list(np.array(state["R"], dtype=float)) if "R" in state else []
        self.H = list(np.array(state["H"], dtype=float)) if "H" in state else []


def make_accelerator(name: str):
    if name == "anderson-reuse":
        return Anderson(reuse=3)
    return {"gauss-seidel": GaussSeidel, "aitken": Aitken, "anderson": Anderson}[name]()
