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


__all__ = ["clean_mesh", "remove_degenerate_faces", "largest_component"]
