"""Mesh cleaning after marching cubes: degenerate faces, the largest component."""

from __future__ import annotations

import numpy as np


def remove_degenerate_faces(mesh):
    """A copy of ``mesh`` without degenerate faces and unused vertices.

    Degenerate = a face that repeats a vertex once coincident vertices are merged
    (marching cubes emits them where the TSDF is exactly zero at a grid point), or
    that touches a non-finite vertex. Zero-area slivers with three distinct vertices
    are kept on purpose: dropping one opens a T-junction hole in an otherwise closed
    surface.

    Args:
        mesh: ``trimesh.Trimesh``.
    """
    out = mesh.copy()
    out.merge_vertices()
    f = np.asarray(out.faces)
    if len(f) == 0:
        return out
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    finite = np.all(np.isfinite(np.asarray(out.vertices)), axis=1)
    keep &= finite[f].all(axis=1)
    out.update_faces(keep)
    out.remove_unreferenced_vertices()
    return out


def largest_component(mesh):
    """The connected component (through shared edges) with the most faces."""
    import trimesh

    if len(mesh.faces) == 0:
        return mesh.copy()
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency,
                                                      node_count=len(mesh.faces))
    best = np.argmax(np.bincount(labels))
    out = mesh.copy()
    out.update_faces(labels == best)
    out.remove_unreferenced_vertices()
    return out


def clean_mesh(mesh, *, keep_largest: bool = True):
    """Merges coincident vertices, drops degenerate faces, keeps the largest component.

    Args:
        mesh: ``trimesh.Trimesh`` (e.g. from marching cubes).
        keep_largest: keep only the component with the most faces (floaters from
            stray surfels and TSDF noise go).

    Returns:
        A new ``trimesh.Trimesh``.
    """
    out = remove_degenerate_faces(mesh)
    return largest_component(out) if keep_largest else out


#: Taubin's two factors (Taubin 1995): a smoothing step by ``TAUBIN_LAMBDA`` of the umbrella
#: Laplacian, then an inflating one by ``TAUBIN_MU`` (> lambda, so 1/lambda - 1/mu = 0.11: the
#: pass band's edge), so the mesh keeps its volume where plain Laplacian smoothing shrinks it.
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = 0.53


def taubin_smooth(mesh, iterations: int):
    """A copy of ``mesh`` after ``iterations`` Taubin steps (alternately smoothing and
    inflating; volume about kept). Written here rather than left to ``trimesh.smoothing.
    filter_taubin`` alone because of its sign: it subtracts ``nu`` times the Laplacian on the
    inflating steps, so its ``nu`` is Taubin's mu *negated* (positive); a negative one makes
    every step shrink."""
    import trimesh

    if iterations < 0:
        raise ValueError(f"taubin_smooth(): iterations={iterations} must be >= 0")
    out = mesh.copy()
    if iterations:
        trimesh.smoothing.filter_taubin(out, lamb=TAUBIN_LAMBDA, nu=TAUBIN_MU, iterations=int(iterations))
    return out


__all__ = ["clean_mesh", "remove_degenerate_faces", "largest_component", "taubin_smooth",
           "TAUBIN_LAMBDA", "TAUBIN_MU"]
