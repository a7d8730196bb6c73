"""The dual graph of any closed triangle mesh (MeshDualGraph) and the half-edge pairing under it."""
import numpy as np
import pytest
import torch
import trimesh
from torch_geometric.data import Batch, Data
from torch_geometric.utils import from_trimesh

from sphgnn import mesh
from sphgnn.graph import MeshDualGraph, MeshGraph, mesh_dual_graph, sphere_graph
from sphgnn.nn import MeshConv, OrientedMeshConv


def shapes():
    return {"torus": trimesh.creation.torus(major_radius=1.0, minor_radius=0.3),
            "box": trimesh.creation.box(extents=(1.0, 2.0, 3.0)).subdivide(),
            "capsule": trimesh.creation.capsule(height=1.0, radius=0.4)}


@pytest.mark.parametrize("name", ["torus", "box", "capsule"])
def test_dual_graph_matches_trimesh_adjacency_and_geometry(name):
    m = shapes()[name]
    g = MeshDualGraph()(from_trimesh(m))
    F = len(m.faces)
    assert isinstance(g, MeshGraph) and g.num_nodes == F and g.edge_index.shape == (2, 3 * F)
    pairs = {tuple(sorted(p)) for p in m.face_adjacency.tolist()}
    ours = {tuple(sorted((f, int(n)))) for f, row in enumerate(g.nbr.tolist()) for n in row}
    assert ours == pairs
    # slot k is the face across edge (v_k, v_k+1), and rev points back across the same edge
    faces = m.faces
    f = np.arange(F)[:, None]
    nbr, rev = g.nbr.numpy(), g.rev.numpy()
    np.testing.assert_array_equal(nbr[nbr, rev], np.broadcast_to(f, nbr.shape))
    for k in range(3):
        np.testing.assert_array_equal(faces[f[:, 0], k], faces[nbr[:, k], (rev[:, k] + 1) % 3])
    np.testing.assert_allclose(g.pos.numpy(), m.triangles_center, atol=1e-6)
    np.testing.assert_allclose(g.area.numpy(), m.area_faces, rtol=1e-5)
    np.testing.assert_allclose(g.normal.numpy(), m.face_normals, atol=1e-5)
    assert torch.equal(g.orientation, torch.zeros(F, dtype=torch.long))


def test_dual_graph_of_the_icosphere_is_sphere_graph():
    for labelling in mesh.LABELLINGS:
        v, f = mesh.icosphere(3, labelling)
        g = mesh_dual_graph(torch.from_numpy(v.copy()), torch.from_numpy(f.T.copy()))
        ref = sphere_graph(3, labelling)
        for key in ("edge_index", "edge_type", "nbr", "rev"):
            assert torch.equal(g[key], ref[key]), key
        assert (torch.einsum("fi,fi->f", g.normal, g.pos) > 0).all()  # outward winding


def test_layers_run_on_a_batch_of_dual_graphs_both_paths_agree():
    graphs = [MeshDualGraph()(from_trimesh(m)) for m in shapes().values()]
    batch = Batch.from_data_list(graphs)
    x = torch.randn(batch.num_nodes, 5)
    for conv in (MeshConv(5, 4), OrientedMeshConv(5, 4)):
        generic = conv(x, batch.edge_index, batch.edge_type, orientation=batch.orientation)
        torch.testing.assert_close(conv(x, nbr=batch.nbr, orientation=batch.orientation), generic,
                                   rtol=1e-5, atol=1e-6)
        offset = 0
        for g in graphs:  # the batch is the disjoint union
            one = conv(x[offset:offset + g.num_nodes], nbr=g.nbr, orientation=g.orientation)
            torch.testing.assert_close(generic[offset:offset + g.num_nodes], one, rtol=1e-5, atol=1e-6)
            offset += g.num_nodes


def test_bad_meshes_are_named():
    box = trimesh.creation.box()
    faces = box.faces
    cases = {
        "open mesh: the edge lies on one face only": faces[:-1],
        "non-manifold: the edge lies on 3 faces": np.concatenate([faces, faces[:1]]),
        "not consistently wound": np.concatenate([faces[:-1], faces[-1:, ::-1]]),
        "repeats a vertex": np.concatenate([faces, [[0, 0, 1]]]),
    }
    pos = torch.from_numpy(box.vertices).float()
    for message, bad in cases.items():
        with pytest.raises(ValueError, match=message):
            mesh_dual_graph(pos, torch.from_numpy(np.ascontiguousarray(bad.T)))
    with pytest.raises(ValueError, match=r"edge \(\d+, \d+\) of face\(s\) \[\d+\]"):  # names the edge and face
        mesh.half_edge_twins(faces[:-1])
    with pytest.raises(ValueError, match=r"face must be \[3, F\]"):
        mesh_dual_graph(pos, torch.from_numpy(faces))
    with pytest.raises(ValueError, match=r"pos must be a float tensor \[V, 3\]"):
        mesh_dual_graph(pos.long(), torch.from_numpy(faces.T.copy()))
    with pytest.raises(ValueError, match="needs data.pos"):
        MeshDualGraph()(Data(pos=pos))
