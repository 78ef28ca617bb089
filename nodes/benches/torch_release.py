"""Time the authors' own PyTorch release at the released size, for `stablehand bench model
--torch PYTHON --official DIR`. This file holds no code of the release: it imports it from the
checkout DIR (`huajian-zeng/stablehand`), builds its modules from an args namespace of the
released size (random weights: timing only), and times on inputs of the shapes our bench uses:

- `release N-step solve, batch 1`: the quality gate and the release's own sampler
  (`FlowMatchingScheduler.sample_with_quality_schedule`, N DiT forwards) on one clip;
- `release QN, T = T`: one quality-network forward.

argv[1]: JSON {"official": DIR, "frames": T, "steps": N, "threads": K}. Prints JSON records
[{"name", "ms"}] with the names of our rows.
"""

import argparse
import json
import sys
import time

cfg = json.loads(sys.argv[1])
sys.path.insert(0, cfg["official"])

import torch  # noqa: E402
from diffusion.flow_matching import FlowMatchingScheduler  # noqa: E402
from utils.model_util import create_model_and_scheduler  # noqa: E402

torch.set_num_threads(cfg["threads"])
torch.manual_seed(0)
T, N = cfg["frames"], cfg["steps"]
S, V, P = 1024, 1280, 256

# The released architecture (official-release.md §3.1, §3.6); every unsupported switch off.
OFF = dict.fromkeys(
    [
        "action_feat_dim", "action_in_dit", "use_skeleton_token", "use_mask_signal",
        "presence_head", "q_adaln_perhand", "detection_aware_attn", "dit_depth_cond_dim",
        "qn_cam_ca_dim", "qn_cross_hand_attention", "qn_delta_dim", "qn_depth_drop_abs",
        "qn_geo_layernorm", "qn_kpt2d_dim", "qn_proposal_trans_layernorm", "qn_reproj_dim",
        "qn_scene_feat_dim", "qn_visual_layernorm", "qn_visual_perhand", "qn_visual_proj_dim",
    ],
    0,
)
args = argparse.Namespace(
    **OFF,
    layers=8, heads=8, modality_tokens=True, q_adaln=True, use_percomp_q=True,
    scene_feat_dim=S, visual_dim=V, vit_obs_mode="perhand", dit_visual_proj_dim=P,
    vit_obs_missing_token=True, cross_attn_order="scene,action,head,obs", no_eff_t=False,
    no_crop_embed=False, no_tarope=False, no_quality_cond_gate=False, no_obs_attn_bias=False,
    betas_input_ln=False, zero_init=False, fm_pred_type="v",
    qn_arch="transformer_cam_state", q_granularity=2, qn_d_model=256, qn_heads=4, qn_layers=4,
    qn_cam_feat_dim=9, qn_da3_depth_dim=3, qn_da3_depth_layernorm=False,
    qn_output_percomp=True, qn_output_mode="error", qn_no_det_flag=False,
)
model, _, gate, _ = create_model_and_scheduler(args)
# The standalone QN takes no visual input (in = 67), as the released one.
qn_args = argparse.Namespace(**dict(vars(args), visual_dim=0, scene_feat_dim=0))
_, qn, _, _ = create_model_and_scheduler(qn_args)
for m in (model, gate, qn):
    m.eval()
scheduler = FlowMatchingScheduler()


def best_of(reps, f):
    f()
    ts = []
    for _ in range(reps):
        s = time.perf_counter()
        f()
        ts.append(time.perf_counter() - s)
    ts.sort()
    return ts[len(ts) // 2]


q = torch.rand(1, T, 4)
q_gate = torch.stack([q[..., :2].mean(-1), q[..., 2:].mean(-1)], dim=-1)
proposal = torch.randn(1, T, 108)
vit = torch.randn(1, T, 2, V)
cond = dict(
    head_motion_feats=torch.randn(1, T, 9), scene_feats=torch.randn(1, T, S),
    betas=torch.randn(1, 20), attention_mask=torch.ones(1, T, dtype=torch.bool),
    crop_info=torch.tensor([[0.0, 1.0, 0.0]]), q_per_frame=q,
)
q_dim = torch.zeros(1, 108, T)
for h, off in enumerate((0, 54)):
    qw, qf = q[:, :, 2 * h][:, None, :], q[:, :, 2 * h + 1][:, None, :]
    q_dim[:, off:off + 6] = qw
    q_dim[:, off + 51:off + 54] = qw
    q_dim[:, off + 6:off + 51] = qf


def solve():
    tokens, bias = gate(proposal, q_gate, vit_feats_perhand=vit)
    kwargs = dict(cond, obs_gated_tokens=tokens, obs_attn_bias=bias)
    return scheduler.sample_with_quality_schedule(
        model, shape=(1, 108, T), quality_left=q_gate[:, :, 0], quality_right=q_gate[:, :, 1],
        x_proposal=proposal.transpose(1, 2), model_kwargs=kwargs, num_steps=N,
        device=torch.device("cpu"), q_per_dim=q_dim)


qn_in = dict(mano_proposal=torch.randn(1, T, 108), raw_confidence=torch.rand(1, T, 2),
             cam_feats=torch.randn(1, T, 9), da3_depth_signal=torch.randn(1, T, 2, 3))
with torch.no_grad():
    recs = [
        {"name": f"release {N}-step solve, batch 1", "ms": 1e3 * best_of(1, solve)},
        {"name": f"release QN, T = {T}", "ms": 1e3 * best_of(5, lambda: qn(**qn_in))},
    ]
print(json.dumps(recs))
