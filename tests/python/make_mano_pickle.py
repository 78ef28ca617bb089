"""Write a format-faithful stand-in for the MANO model files, and reference outputs.

The real MANO_{LEFT,RIGHT}.pkl need registration, so tests build files with the same structure:
a protocol-2 pickle of a dict holding numpy arrays, a chumpy `Ch` object (here a stand-in class
of the same module path) for `shapedirs`, a scipy CSC matrix for `J_regressor`, and the extra
keys the real files carry. Values are random but valid (778 vertices, 16 joints, 10 betas,
skinning weights summing to one).

The reference forward pass below is an independent numpy transcription of smplx's MANO layer
(`lbs`: Rodrigues with the +1e-8 norm offset, pose blend shapes, rigid transforms, skinning),
so the Rust loader and FK are checked against it, not against themselves.

usage: make_mano_pickle.py OUT_DIR SEED
"""

import json
import os
import pickle
import sys
import tempfile

import numpy as np
import scipy.sparse

PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
TIPS = [744, 320, 443, 554, 671]


def install_fake_chumpy():
    """A module `chumpy.ch` with a class `Ch` that keeps its array in `self.x`, like chumpy."""
    root = tempfile.mkdtemp()
    os.makedirs(os.path.join(root, "chumpy"))
    open(os.path.join(root, "chumpy", "__init__.py"), "w").close()
    with open(os.path.join(root, "chumpy", "ch.py"), "w") as f:
        f.write("class Ch(object):\n    def __init__(self, x):\n        self.x = x\n        self._dirty_vars = set()\n")
    sys.path.insert(0, root)
    import chumpy.ch

    return chumpy.ch.Ch


def make_model(rng, V=778):
    J_dense = np.zeros((16, V))
    for j in range(16):
        idx = rng.choice(V, size=6, replace=False)
        J_dense[j, idx] = rng.dirichlet(np.ones(6))
    weights = rng.dirichlet(np.ones(16) * 0.3, size=V)
    comps = np.linalg.qr(rng.normal(size=(45, 45)))[0]
    return {
        "v_template": rng.normal(scale=0.05, size=(V, 3)),
        "shapedirs": rng.normal(scale=0.01, size=(V, 3, 10)),
        "posedirs": rng.normal(scale=0.002, size=(V, 3, 135)),
        "J_regressor": J_dense,
        "weights": weights,
        "kintree_table": np.array([[4294967295] + PARENTS[1:], list(range(16))], dtype=np.int64),
        "hands_components": comps,
        "hands_mean": rng.normal(scale=0.1, size=45),
        "f": rng.integers(0, V, size=(1538, 3)).astype(np.uint32),
        "J": rng.normal(size=(16, 3)),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def rodrigues(v):
    angle = np.linalg.norm(v + 1e-8)
    k = v / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def mano_forward(m, betas, global_orient, full_pose, transl):
    v_shaped = m["v_template"] + np.einsum("vck,k->vc", m["shapedirs"], betas)
    J = m["J_regressor"] @ v_shaped
    rots = np.stack([rodrigues(r) for r in np.concatenate([global_orient[None], full_pose.reshape(15, 3)])])
    pose_feature = (rots[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + np.einsum("vck,k->vc", m["posedirs"], pose_feature)
    T = np.zeros((16, 4, 4))
    for i in range(16):
        M = np.eye(4)
        M[:3, :3] = rots[i]
        M[:3, 3] = J[i] - (J[PARENTS[i]] if i > 0 else 0)
        T[i] = M if i == 0 else T[PARENTS[i]] @ M
    joints = T[:, :3, 3].copy()
    rel = T.copy()
    rel[:, :3, 3] -= np.einsum("jab,jb->ja", T[:, :3, :3], J)
    Tv = np.einsum("vj,jab->vab", m["weights"], rel)
    verts = np.einsum("vab,vb->va", Tv[:, :3, :3], v_posed) + Tv[:, :3, 3]
    return np.concatenate([joints, verts[TIPS]]) + transl, J


def main():
    out, seed = sys.argv[1], int(sys.argv[2])
    rng = np.random.default_rng(seed)
    Ch = install_fake_chumpy()
    model = make_model(rng)
    on_disk = dict(model)
    on_disk["shapedirs"] = Ch(model["shapedirs"])
    on_disk["J_regressor"] = scipy.sparse.csc_matrix(model["J_regressor"])
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "MANO_RIGHT.pkl"), "wb") as f:
        pickle.dump(on_disk, f, protocol=2)
    np.savez_compressed(os.path.join(out, "MANO_RIGHT.npz"), **{k: v for k, v in model.items() if isinstance(v, np.ndarray)})

    betas = rng.normal(size=10)
    pca = rng.normal(scale=0.8, size=15)
    global_orient = rng.normal(scale=0.7, size=3)
    transl = rng.normal(scale=0.3, size=3)
    # HOT3D convention: 15 PCA coefficients, flat_hand_mean = False.
    full_pose = pca @ model["hands_components"][:15] + model["hands_mean"]
    keypoints, J = mano_forward(model, betas, global_orient, full_pose, transl)
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump(
            {
                "betas": betas.tolist(),
                "pca": pca.tolist(),
                "global_orient": global_orient.tolist(),
                "transl": transl.tolist(),
                "full_pose": full_pose.tolist(),
                "rest_joints": J.tolist(),
                "keypoints": keypoints.tolist(),
            },
            f,
        )


if __name__ == "__main__":
    main()
