"""Manufactured solutions for verifying the baseline's mechanics block.

A smooth displacement u*(X) and GPCR field ξ*(X) on the disk are made exact
solutions of the (quasi-static, η = 0) momentum balance with the follower rim
traction by adding the body force and rim traction they leave over:

    b = −∇0·(K_r P0)(u*, ξ*)            in Ω   (4th-order central differences, step 1e-3 µm)
    g = (K_r P0)(u*, ξ*) N − T_R(u*) N   on the rim (facet normals N of the polygonal mesh)

Both are evaluated at the solver's quadrature points, so the discrete problem
on the polygonal domain has u* as its exact solution and the P1 error is
pure discretisation error (expected L2 order 2, H1 order 1).

u* = a X + c (sin(πX1/R) cos(πX2/(2R)), sin(πX2/R) cos(πX1/(2R))) is odd in X1 (u1) /
X2 (u2) and its mean rotation vanishes by symmetry, so it satisfies the rigid-mode
constraints on a symmetric disk.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .. import kinetics
from ..constitutive import nominal_stress_components

__all__ = ["ManufacturedMechanics"]


@dataclasses.dataclass(frozen=True)
class ManufacturedMechanics:
    """u*, ξ* and the loads that make them exact (field-first arrays: X is (2, ...))."""
    radius: float = 5.0
    stretch: float = 0.05        # a
    wave: float = 0.08           # c π / R, the amplitude of the wavy strain
    xi_mean: float = 0.1
    xi_amplitude: float = 0.08
    zeta: float = 0.01

    def u(self, X):
        R, a, c = self.radius, self.stretch, self.wave * self.radius / np.pi
        k, k2 = np.pi / R, np.pi / (2 * R)
        return np.stack([a * X[0] + c * np.sin(k * X[0]) * np.cos(k2 * X[1]),
                         a * X[1] + c * np.sin(k * X[1]) * np.cos(k2 * X[0])])

    def grad_u(self, X):
        R, a, c = self.radius, self.stretch, self.wave * self.radius / np.pi
        k, k2 = np.pi / R, np.pi / (2 * R)
        g11 = a + c * k * np.cos(k * X[0]) * np.cos(k2 * X[1])
        g12 = -c * k2 * np.sin(k * X[0]) * np.sin(k2 * X[1])
        g22 = a + c * k * np.cos(k * X[1]) * np.cos(k2 * X[0])
        g21 = -c * k2 * np.sin(k * X[1]) * np.sin(k2 * X[0])
        return np.stack([np.stack([g11, g12]), np.stack([g21, g22])])

    def phi(self, X):
        """φ* = 1/det(I + ∇u*)."""
        g = self.grad_u(X)
        return 1.0 / ((1 + g[0, 0]) * (1 + g[1, 1]) - g[0, 1] * g[1, 0])

    def xi(self, X):
        k = np.pi / self.radius
        return self.xi_mean + self.xi_amplitude * np.cos(k * X[0]) * np.cos(k * X[1])

    def stress(self, X, prm):
        """K_r P0 at X (nested lists [a][b] of arrays), η = 0."""
        xi = self.xi(X)
        W = kinetics.thickening(xi, self.zeta, prm.w_xi, prm.w_zeta, prm.xi0, prm.zeta0)
        Kr = kinetics.remodelling_jacobian(xi, self.zeta, prm.density_ratio, prm.xi0, prm.zeta0)
        P, _ = nominal_stress_components(self.grad_u(X), None, W, None, prm.shear_modulus)
        return [[Kr * P[a][b] for b in range(2)] for a in range(2)]

    def body_force(self, X, prm, h=1e-3):
        """b = −∇0·(K_r P0) by 4th-order central differences; X (..., 2) -> (..., 2)."""
        Xf = np.moveaxis(np.asarray(X, float), -1, 0)
        div = [0.0, 0.0]
        for b in range(2):
            e = np.zeros((2,) + (1,) * (Xf.ndim - 1))
            e[b] = h
            Pp1, Pm1 = self.stress(Xf + e, prm), self.stress(Xf - e, prm)
            Pp2, Pm2 = self.stress(Xf + 2 * e, prm), self.stress(Xf - 2 * e, prm)
            for a in range(2):
                div[a] = div[a] + (8 * (Pp1[a][b] - Pm1[a][b]) - (Pp2[a][b] - Pm2[a][b])) / (12 * h)
        return -np.moveaxis(np.stack(div), 0, -1)

    def rim_traction(self, X, N, prm):
        """g = (K_r P0) N − T_R N with T_R = p_o (1 + u*·X/|X|²)/J0*; X, N (..., 2) -> (..., 2)."""
        Xf = np.moveaxis(np.asarray(X, float), -1, 0)
        Nf = np.moveaxis(np.asarray(N, float), -1, 0)
        P = self.stress(Xf, prm)
        u, g = self.u(Xf), self.grad_u(Xf)
        J = (1 + g[0, 0]) * (1 + g[1, 1]) - g[0, 1] * g[1, 0]
        TR = prm.outer_pressure * (1 + (u[0] * Xf[0] + u[1] * Xf[1]) / (Xf[0] ** 2 + Xf[1] ** 2)) / J
        out = [P[a][0] * Nf[0] + P[a][1] * Nf[1] - TR * Nf[a] for a in range(2)]
        return np.moveaxis(np.stack(out), 0, -1)

    def solver(self, mesh, scene, **options):
        """A MonolithicSolver (scene model forced to "mechanics", η = 0) loaded with b and g and
        with ξ = ξ* at the nodes."""
        from .solver import MonolithicSolver
        from .pointwise import PointParameters
        scene = scene.replace(scene={"model": "mechanics"}, viscosity={"law": "newtonian", "eta0": 0.0},
                              initial={"zeta": self.zeta})
        prm = PointParameters.from_scene(scene)
        s = MonolithicSolver(mesh, scene, body_force=lambda X: self.body_force(X, prm),
                             rim_traction=lambda X, N: self.rim_traction(X, N, prm), **options)
        s.set_fields(xi=self.xi(s.skmesh.p))
        # the rigid gauge of u*: its own moments (a Gmsh disk is only nearly symmetric)
        exact = s.U.copy()
        exact[:, 0:2] = self.u(s.skmesh.p).T
        s.constraint_target = s.constraint_moments(exact)
        return s

    def errors(self, solver):
        """L2 and H1-seminorm errors of u (quadrature of the solver's order on the triangles)."""
        e = solver.elem
        Z = e.interpolate(solver.U)                       # (n, q, 6, 3)
        Xf = np.moveaxis(e.X, -1, 0)
        du = Z[..., 0:2, 0] - np.moveaxis(self.u(Xf), 0, -1)
        dg = Z[..., 0:2, 1:3] - np.moveaxis(self.grad_u(Xf), (0, 1), (-2, -1))
        l2 = np.sqrt(np.sum(np.sum(du ** 2, axis=-1) * e.dx))
        h1 = np.sqrt(np.sum(np.sum(dg ** 2, axis=(-1, -2)) * e.dx))
        ref = np.sqrt(np.sum(np.sum(np.moveaxis(self.u(Xf), 0, -1) ** 2, axis=-1) * e.dx))
        return {"l2": float(l2), "h1": float(h1), "l2_relative": float(l2 / ref)}
