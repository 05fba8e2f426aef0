"""Polygon grains as clumps of spheres, in the x-y plane (shared by the scripts of this folder).

Runs under YADE's interpreter: imports YADE, the standard library and numpy only.

A convex polygon (vertices CCW, body frame about its centroid) becomes a clump of spheres of
radius r centred on the polygon shrunk inward by r (the intersection of the edge half-planes moved
in by r), spaced at most `spacing`·r along the shrunk outline, plus one interior sphere whose
density puts the clump's centre of mass on the polygon's centroid (YADE's appendClumped takes the
centre from the members' density × volume, not from state.mass). The union of the outline spheres
is the polygon with its corners rounded to radius r and shallow grooves between neighbours:

    groove depth = r (1 − sqrt(1 − (s/2r)²))      (s the centre spacing; 0.24 r at s = 1.3 r,
                                                   0.032 r at s = 0.5 r)

Mass and inertia are then overwritten with the polygon's 2D values (per metre of thickness: the
extrusion is 1 m, so YADE forces are N per metre, as in incore).
"""
import json
import math
import os

import numpy as np
from polygons import (area, centroid, clip_halfplane, clip_rect, corner_centres,  # noqa: F401
                      outline_centres, shrink, world)
from yade import Quaternion, Vector3, utils
from yade.wrapper import (FrictMat, Ig2_Sphere_Sphere_ScGeom, Ig2_Wall_Sphere_ScGeom,
                          Ip2_FrictMat_FrictMat_FrictPhys, Ip2_ViscElMat_ViscElMat_ViscElPhys,
                          Law2_ScGeom_FrictPhys_CundallStrack, Law2_ScGeom_ViscElPhys_Basic,
                          MatchMaker, ViscElMat)


# The YADE engine's numerical settings (confined_box.py, friction_test.py), read from
# defaults.json (also read by studies/yade_engine.py, so that params.json records the resolved
# values). Meaning and units: yade_scripts/README.md. Every key can be overridden from
# params.json's "yade" table or friction_test.py's command line.
with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "defaults.json")) as _fh:
    DEFAULTS = json.load(_fh)


class ContactModel:
    """Materials and contact functors of one run (every sphere contact has the same kn, ks, cn).

    law 'viscel': Ip2_ViscElMat_ViscElMat_ViscElPhys + Law2_ScGeom_ViscElPhys_Basic, a linear
    spring–dashpot in the normal direction (kn, cn; YADE puts the two materials' values in
    series, so each material carries 2kn, 2cn) and a Coulomb-limited spring ks tangentially;
    law 'frict': Ip2_FrictMat_FrictMat_FrictPhys + Law2_ScGeom_FrictPhys_CundallStrack (no
    dissipation but friction: kn = E·r for two spheres of radius r and for a sphere on a wall,
    ks = poisson·kn; so E = kn/r, and the corner spheres get E = kn/rc).
    Friction per material pair by a MatchMaker: grain–grain mu_gg, grain–hwall mu_hwall,
    grain–vwall mu_vwall."""

    def __init__(self, O, law, kn, ks_ratio, cn, r, rc, mu_gg, mu_hwall, mu_vwall):
        self.O, self.law, self.kn, self.ks_ratio, self.cn, self.r = O, law, kn, ks_ratio, cn, r
        self.rc = rc
        if law not in ("viscel", "frict"):
            raise ValueError(f"unknown contact law {law!r}")
        self.grain = self._mat(r, mu_gg, 1000.0, "grain")
        self.corner = self._mat(rc if rc > 0 else r, mu_gg, 1000.0, "corner")
        self.hwall = self._mat(r, mu_hwall, 1000.0, "hwall")
        self.vwall = self._mat(r, mu_vwall, 1000.0, "vwall")
        ids = [m.id for m in (self.grain, self.corner)]
        pairs = []
        for a in ids:
            pairs += [(a, self.hwall.id, math.atan(mu_hwall)), (a, self.vwall.id, math.atan(mu_vwall))]
            pairs += [(a, b, math.atan(mu_gg)) for b in ids]
        self.match = MatchMaker(matches=tuple(pairs), algo="min")

    def _mat(self, radius, mu, density, label):
        if self.law == "viscel":
            m = ViscElMat(kn=2.0 * self.kn, ks=2.0 * self.kn * self.ks_ratio, cn=2.0 * self.cn,
                          cs=0.0, frictionAngle=math.atan(mu), density=density, label=label)
        else:
            m = FrictMat(young=self.kn / radius, poisson=self.ks_ratio, frictionAngle=math.atan(mu),
                         density=density, label=label)
        self.O.materials.append(m)
        return m

    def interior(self, density):
        """A material of the given density for a clump's interior sphere (never in contact)."""
        return self._mat(self.r, 0.0, density, "")

    def functors(self):
        if self.law == "viscel":
            ip2, law2 = Ip2_ViscElMat_ViscElMat_ViscElPhys(frictAngle=self.match), Law2_ScGeom_ViscElPhys_Basic()
        else:
            ip2, law2 = Ip2_FrictMat_FrictMat_FrictPhys(frictAngle=self.match), Law2_ScGeom_FrictPhys_CundallStrack()
        return [Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()], [ip2], [law2]


def add_polygon_clump(O, model, verts, x, y, th, mass, inertia, spacing):
    """Append one polygon clump; returns (clump id, member ids, number of outline spheres).

    model: the ContactModel (radius r, corner radius rc, materials); rc > 0 adds one sphere of
    radius rc tangent to both edges at each corner, which sharpens the
    corners rounded to r by the outline spheres (a corner of interior angle α then sits
    rc (1/sin(α/2) − 1) inside the polygon's vertex instead of r (1/sin(α/2) − 1)). The interior
    sphere gets its own material, of the same contact properties, whose density puts the
    clump's centre on (x, y)."""
    r, rc, rho = model.r, model.rc, model.grain.density
    pts = world(outline_centres(verts, r, spacing), x, y, th)
    cpts = world(corner_centres(verts, rc), x, y, th) if rc > 0 else np.zeros((0, 2))
    n_out = len(pts) + len(cpts)
    c = np.array([x, y])
    vol = 4.0 / 3.0 * math.pi * r ** 3
    vol_c = 4.0 / 3.0 * math.pi * rc ** 3
    m_out = len(pts) * rho * vol + len(cpts) * rho * vol_c
    c_out = (pts.sum(axis=0) * vol + cpts.sum(axis=0) * vol_c) * rho / m_out
    # interior sphere of mass m_i at p_i: (m_out c_out + m_i p_i) / (m_out + m_i) = c
    m_i = m_out
    p_i = c + (m_out / m_i) * (c - c_out)
    r_i = r
    rho_i = m_i / vol
    bodies = [utils.sphere(Vector3(p[0], p[1], 0.0), r, material=model.grain) for p in pts]
    bodies += [utils.sphere(Vector3(p[0], p[1], 0.0), rc, material=model.corner) for p in cpts]
    bodies.append(utils.sphere(Vector3(p_i[0], p_i[1], 0.0), r_i, material=model.interior(rho_i)))
    cid, ids = O.bodies.appendClumped(bodies)
    b = O.bodies[cid]
    b.state.mass = float(mass)
    b.state.inertia = Vector3(inertia, inertia, inertia)
    b.state.blockedDOFs = 'zXY'
    return cid, ids, n_out


def quat_angle_z(q_now, q_ref):
    """Rotation angle about z taking orientation q_ref to q_now (rad, in (−π, π])."""
    v = (q_now * q_ref.conjugate()).Rotate(Vector3(1.0, 0.0, 0.0))
    return math.atan2(v[1], v[0])
