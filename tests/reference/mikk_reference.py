"""Slow, obvious references for baker.tangents: plain Python loops, dicts and recursion, no numba.

`mikktspace_reference` follows MikkTSpace step by step as Blender implements it, in float32 scalars (numpy's
float32 arithmetic rounds every operation as C float arithmetic does), so on any mesh it should give the same
bits as the fast kernels. `per_triangle_reference` is the seed's frames, corner by corner, in float64.
Only for small meshes: the recursion is as deep as a vertex's valence and everything is O(n) Python objects.
"""
from __future__ import annotations

import math
import sys

import numpy as np

F32 = np.float32
FLT_MIN = F32(np.finfo(np.float32).tiny)


# -- float32 vector helpers -----------------------------------------------------------------------------------


def v3(a):
    return (F32(a[0]), F32(a[1]), F32(a[2]))


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def normalize(a):
    length = np.sqrt(dot(a, a))
    if length != F32(0.0):
        return scale(a, F32(1.0) / length)
    return a


def project(n, v):
    return normalize(sub(v, scale(n, dot(n, v))))


def not_zero(x):
    return abs(x) > FLT_MIN


def fast_acos(x):
    f = abs(x)
    m = F32(1.0) - (F32(1.0) - f) if f < F32(1.0) else F32(1.0)
    a = np.sqrt(F32(1.0) - m) * (
        F32(1.5707963267) + m * (F32(-0.213300989) + m * (F32(0.077980478) + m * F32(-0.02164095)))
    )
    return F32(3.1415926535897932) - a if x < 0 else a


# -- the faces MikkTSpace sees --------------------------------------------------------------------------------


def faces_of(mesh):
    """[(corner list)], each corner (t, c), 3 or 4 per face: quads (two consecutive fan triangles with one
    face id, same mesh id, shared corners' data equal) merged back."""
    tris = [tuple(int(i) for i in t) for t in mesh.triangles]
    fid = [int(f) for f in mesh.face_ids]
    mid = [int(m) for m in mesh.mesh_ids]
    uv = np.asarray(mesh.corner_uvs, np.float32)
    nrm = np.asarray(mesh.corner_normals, np.float32)

    def same(t0, c0, t1, c1):
        return uv[t0, c0].tobytes() == uv[t1, c1].tobytes() and nrm[t0, c0].tobytes() == nrm[t1, c1].tobytes()

    faces = []
    t = 0
    while t < len(tris):
        run = 1
        while t + run < len(tris) and fid[t + run] == fid[t]:
            run += 1
        is_quad = False
        if run == 2:
            a, b = tris[t], tris[t + 1]
            is_quad = (
                b[0] == a[0]
                and b[1] == a[2]
                and b[2] not in a
                and mid[t] == mid[t + 1]
                and same(t, 0, t + 1, 0)
                and same(t, 2, t + 1, 1)
            )
        if is_quad:
            faces.append([(t, 0), (t, 1), (t, 2), (t + 1, 2)])
            t += 2
        else:
            for k in range(run):
                faces.append([(t + k, 0), (t + k, 1), (t + k, 2)])
            t += run
    return faces


# -- MikkTSpace -----------------------------------------------------------------------------------------------


def mikktspace_reference(mesh):
    """(tangents (T,3,3) float32, signs (T,3) float32) for a baker.mesh.Mesh."""
    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    positions = np.asarray(mesh.positions).astype(np.float32)
    tris_in = np.asarray(mesh.triangles)
    uvs = np.asarray(mesh.corner_uvs, np.float32)
    nrms = np.asarray(mesh.corner_normals, np.float32)
    faces = faces_of(mesh)

    # A "vertex" is (face, k). Its data:
    def P(v):
        t, c = faces[v[0]][v[1]]
        return v3(positions[tris_in[t, c]])

    def N(v):
        t, c = faces[v[0]][v[1]]
        return v3(nrms[t, c])

    def UV(v):
        t, c = faces[v[0]][v[1]]
        return (F32(uvs[t, c, 0]), F32(uvs[t, c, 1]))

    def bits(v):
        return (
            np.array(P(v), np.float32).tobytes(),
            np.array(N(v), np.float32).tobytes(),
            np.array(UV(v), np.float32).tobytes(),
        )

    # 1. triangles; quads split along the shorter UV diagonal, ties by the shorter position diagonal.
    triangles = []  # dicts
    for f, face in enumerate(faces):
        if len(face) == 3:
            splits = [(0, 1, 2)]
        else:
            uv = [UV((f, k)) for k in range(4)]
            d02x, d02y = uv[2][0] - uv[0][0], uv[2][1] - uv[0][1]
            d13x, d13y = uv[3][0] - uv[1][0], uv[3][1] - uv[1][1]
            d02 = d02x * d02x + d02y * d02y
            d13 = d13x * d13x + d13y * d13y
            if d02 != d13:
                diag02 = d02 < d13
            else:
                p = [P((f, k)) for k in range(4)]
                diag02 = not (dot(sub(p[3], p[1]), sub(p[3], p[1])) < dot(sub(p[2], p[0]), sub(p[2], p[0])))
            splits = [(0, 1, 2), (0, 2, 3)] if diag02 else [(0, 1, 3), (1, 2, 3)]
        for s in splits:
            triangles.append({"face": f, "fv": s, "verts": [(f, k) for k in s]})

    # 2. weld vertices with bitwise-equal position, normal and uv to the first one met.
    first_seen = {}
    for tri in triangles:
        tri["verts"] = [first_seen.setdefault(bits(v), v) for v in tri["verts"]]

    # 3. degenerate triangles: two equal positions. They go last; a quad with exactly one is marked.
    for tri in triangles:
        p = [P(v) for v in tri["verts"]]
        tri["degen"] = p[0] == p[1] or p[0] == p[2] or p[1] == p[2]
        tri["quad_one_degen"] = False
    for a, b in zip(triangles, triangles[1:]):
        if a["face"] == b["face"] and a["degen"] != b["degen"]:
            a["quad_one_degen"] = b["quad_one_degen"] = True
    good = [tri for tri in triangles if not tri["degen"]]
    bad = [tri for tri in triangles if tri["degen"]]

    # 4. per triangle: orientation, tangent (signed by orientation), group-with-any.
    for tri in good:
        v1, v2, v3_ = (P(v) for v in tri["verts"])
        t1, t2, t3 = (UV(v) for v in tri["verts"])
        t21x, t21y = t2[0] - t1[0], t2[1] - t1[1]
        t31x, t31y = t3[0] - t1[0], t3[1] - t1[1]
        d1, d2 = sub(v2, v1), sub(v3_, v1)
        area = t21x * t31y - t21y * t31x
        os_ = sub(scale(d1, t31y), scale(d2, t21y))
        ot = add(scale(d1, -t31x), scale(d2, t21x))
        tri["orient"] = bool(area > 0)
        tri["tangent"] = (F32(0), F32(0), F32(0))
        tri["any"] = True
        if not_zero(area):
            sign = F32(1.0) if tri["orient"] else F32(-1.0)
            if not_zero(dot(os_, os_)):
                tri["tangent"] = scale(os_, sign / np.sqrt(dot(os_, os_)))
            if not_zero(dot(os_, os_)) and not_zero(dot(ot, ot)):
                tri["any"] = False

    def tex_area(tri):
        t1, t2, t3 = (UV(v) for v in tri["verts"])
        return abs((t2[0] - t1[0]) * (t3[1] - t1[1]) - (t2[1] - t1[1]) * (t3[0] - t1[0]))

    for a, b in zip(good, good[1:]):
        if a["face"] == b["face"] and a["orient"] != b["orient"]:
            if b["any"] or tex_area(a) >= tex_area(b):
                b["orient"] = a["orient"]
            else:
                a["orient"] = b["orient"]

    # 5. neighbours: entries per unordered edge in (triangle, edge) order; each free entry takes the first later
    # free entry that holds the edge reversed.
    for tri in good:
        tri["nb"] = [None, None, None]
    entries = []
    for ti, tri in enumerate(good):
        for i in range(3):
            a, b = tri["verts"][i], tri["verts"][(i + 1) % 3]
            entries.append((min(a, b), max(a, b), ti, i))
    entries.sort(key=lambda e: (e[0], e[1]))  # stable: (triangle, edge) order kept within an edge
    for x, ea in enumerate(entries):
        ta, ia = ea[2], ea[3]
        if good[ta]["nb"][ia] is not None:
            continue
        a0, a1 = good[ta]["verts"][ia], good[ta]["verts"][(ia + 1) % 3]
        for eb in entries[x + 1 :]:
            if (eb[0], eb[1]) != (ea[0], ea[1]):
                break
            tb, ib = eb[2], eb[3]
            if good[tb]["nb"][ib] is not None:
                continue
            if good[tb]["verts"][ib] == a1 and good[tb]["verts"][(ib + 1) % 3] == a0:
                good[ta]["nb"][ia] = tb
                good[tb]["nb"][ib] = ta
                break

    # 6. groups, by recursion exactly as the algorithm states it.
    for tri in good:
        tri["group"] = [None, None, None]
    groups = []  # [rep, orient, tangent]

    def assign(ti, g):
        if ti is None:
            return
        tri = good[ti]
        rep, g_orient = groups[g][0], groups[g][1]
        i = tri["verts"].index(rep)
        if tri["group"][i] is not None:
            return
        if tri["any"] and tri["group"] == [None, None, None]:
            tri["orient"] = g_orient
        if tri["orient"] != g_orient:
            return
        tri["group"][i] = g
        assign(tri["nb"][i], g)
        assign(tri["nb"][(i + 2) % 3], g)

    for tri in good:
        for i in range(3):
            if tri["any"] or tri["group"][i] is not None:
                continue
            g = len(groups)
            groups.append([tri["verts"][i], tri["orient"], (F32(0), F32(0), F32(0))])
            tri["group"][i] = g
            assign(tri["nb"][i], g)
            assign(tri["nb"][(i + 2) % 3], g)

    # 7. group tangents: angle-weighted sum of projected triangle tangents, normalised.
    for tri in good:
        if tri["any"]:
            continue
        for i in range(3):
            g = tri["group"][i]
            if g is None:
                continue
            n = N(tri["verts"][i])
            p0, p1, p2 = (P(tri["verts"][(i + k) % 3]) for k in range(3))
            cos = dot(project(n, sub(p1, p0)), project(n, sub(p2, p0)))
            cos = min(max(cos, F32(-1.0)), F32(1.0))
            groups[g][2] = add(groups[g][2], scale(project(n, tri["tangent"]), fast_acos(cos)))
    for g in groups:
        g[2] = normalize(g[2])

    # 8. a tangent space per face vertex
    spaces = {}  # (face, k) -> [tangent, orient, counter]
    for tri in good:
        for i in range(3):
            g = tri["group"][i]
            if g is None:
                continue
            key = (tri["face"], tri["fv"][i])
            tangent, orient = groups[g][2], groups[g][1]
            if key not in spaces:
                spaces[key] = [tangent, orient, 1]
            else:
                old = spaces[key][0]
                if old != tangent:
                    tangent = normalize(add(old, tangent))
                else:
                    tangent = old
                spaces[key] = [tangent, orient, spaces[key][2] + 1]

    # 9. degenerate triangles copy from the first good corner with their welded vertex ...
    first_good = {}
    for tri in good:
        for i in range(3):
            first_good.setdefault(tri["verts"][i], (tri["face"], tri["fv"][i]))
    for tri in bad:
        if tri["quad_one_degen"]:
            continue
        for i in range(3):
            src = first_good.get(tri["verts"][i])
            if src is not None:
                if src in spaces:
                    spaces[(tri["face"], tri["fv"][i])] = list(spaces[src])
                else:
                    spaces.pop((tri["face"], tri["fv"][i]), None)
    # ... and the fourth corner of a quad with one good triangle copies the good corner at its position.
    for tri in good:
        if not tri["quad_one_degen"]:
            continue
        f = tri["face"]
        missing = [k for k in range(4) if k not in tri["fv"]][0]
        for k in tri["fv"]:
            if P((f, k)) == P((f, missing)):
                if (f, k) in spaces:
                    spaces[(f, missing)] = list(spaces[(f, k)])
                else:
                    spaces.pop((f, missing), None)
                break

    t = len(tris_in)
    tangents = np.zeros((t, 3, 3), np.float32)
    signs = np.zeros((t, 3), np.float32)
    for f, face in enumerate(faces):
        for k in range(len(face)):
            tangent, orient = spaces.get((f, k), [(1.0, 0.0, 0.0), False, 0])[:2]
            # our corners that read this face vertex
            corners = [face[k]]
            if len(face) == 4 and k in (0, 2):
                corners.append((face[3][0], 0 if k == 0 else 1))
            for tc, cc in corners:
                tangents[tc, cc] = tangent
                signs[tc, cc] = 1.0 if orient else -1.0
    return tangents, signs


# -- the seed's per-triangle frames ---------------------------------------------------------------------------


def per_triangle_reference(mesh):
    positions = np.asarray(mesh.positions, np.float64)
    t_count = len(mesh.triangles)
    tangents = np.zeros((t_count, 3, 3))
    signs = np.zeros((t_count, 3))
    for t in range(t_count):
        p0, p1, p2 = (positions[i].astype(np.float64) for i in mesh.triangles[t])
        (u0, v0), (u1, v1), (u2, v2) = (np.asarray(mesh.corner_uvs[t, k], np.float64) for k in range(3))
        ea, eb = p1 - p0, p2 - p0
        au, av, bu, bv = float(u1) - float(u0), float(v1) - float(v0), float(u2) - float(u0), float(v2) - float(v0)
        c = av * bu - au * bv
        # dP/dU = m Ea + n Eb with m au + n bu = 1, m av + n bv = 0 (and 0, 1 for dP/dV)
        solvable = abs(c) > 1e-12 * max(au * au + av * av, bu * bu + bv * bv)
        # and a position area: otherwise dP/du and dP/dv are parallel
        solvable = solvable and np.linalg.norm(np.cross(ea, eb)) > 1e-12 * max(np.dot(ea, ea), np.dot(eb, eb))
        if solvable:
            m, n = np.linalg.solve([[au, bu], [av, bv]], [1.0, 0.0])
            dpdu = m * ea + n * eb
            m, n = np.linalg.solve([[au, bu], [av, bv]], [0.0, 1.0])
            dpdv = m * ea + n * eb
        for k in range(3):
            normal = np.asarray(mesh.corner_normals[t, k], np.float64)
            tan = None
            if solvable:
                g = dpdu - np.dot(normal, dpdu) * normal
                length = math.sqrt(float(np.dot(g, g)))
                if length > 1e-12 * math.sqrt(float(np.dot(dpdu, dpdu))) and length > 0:
                    tan = g / length
            if tan is None:
                tangents[t, k] = np.nan  # arbitrary: only checked for being a unit vector perpendicular to n
                signs[t, k] = 1.0
                continue
            tangents[t, k] = tan
            signs[t, k] = -1.0 if np.dot(dpdv, np.cross(normal, tan)) < 0 else 1.0
    return tangents, signs
