"""TEMOS rifke features: layout, conventions, round trip, wrap fix, gradients."""
import math

import numpy as np
import pytest
import torch

from contactprep import features as F
from contactprep.skeletons import MMM_JOINTS
from mmm_body import STANDING as BODY_NP



def place(body, theta, root_xz, lift=0.0):
    """World joints of ``body`` turned to heading ``theta`` with its root at ``root_xz``:
    (T,) angles, (T, 2) positions -> (T, 21, 3). Independent numpy rotation."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x, z = body[None, :, 0], body[None, :, 2]
    out = np.empty((len(theta), 21, 3))
    out[..., 0] = x * c + z * s + root_xz[:, None, 0]
    out[..., 2] = -x * s + z * c + root_xz[:, None, 1]
    out[..., 1] = body[None, :, 1] + lift
    return out


def expected_canonical(j):
    """Round-trip target computed by hand (numpy): floor (TEMOS softmin of the per-frame
    lowest foot joint) to 0, first root to x=z=0, first heading to 0. (T, 21, 3)."""
    h = j[:, [14, 19, 15, 20], 1].min(axis=1)
    floor = h.min() - np.log(0.5 + np.exp(h.min() - h.max()))
    a = j[0, 16] - j[0, 11] + j[0, 8] - j[0, 5]
    theta0 = math.atan2(-a[2], a[0])
    xz = j[..., [0, 2]] - j[0, 0, [0, 2]]
    c, s = math.cos(theta0), math.sin(theta0)
    out = np.empty_like(j)
    out[..., 0] = xz[..., 0] * c - xz[..., 1] * s
    out[..., 2] = xz[..., 0] * s + xz[..., 1] * c
    out[..., 1] = j[..., 1] - floor
    return out


def test_subsample_step_temos_rule():
    assert F.subsample_step(100) == 8
    assert F.subsample_step(120) == 9
    assert F.subsample_step(12.5) == 1
    assert F.subsample_step(60, 20) == 3
    with pytest.raises(ValueError):
        F.subsample_step(10)
    with pytest.raises(ValueError):
        F.subsample_step(0)
    assert F.subsample(np.arange(17), 100).tolist() == [0, 8, 16]


def test_layout_constants():
    assert F.FEATURE_LAYOUT == "temos-rifke64-v1"
    assert F.HEADING_JOINTS == (11, 16, 5, 8)
    assert F.TEMOS_HEADING_JOINTS == (12, 17, 6, 9)
    f = F.joints_to_features(torch.zeros(3, 21, 3) + torch.as_tensor(BODY_NP, dtype=torch.float32))
    assert f.shape == (3, 64) and f.dtype == torch.float32


def test_walking_straight_known_features():
    """Body facing +z walking +z at 10 mm/frame, feet 30 mm above floor level 0."""
    T, v = 6, 10.0
    root = np.stack([np.zeros(T), v * np.arange(T)], axis=1)
    j = place(BODY_NP, np.zeros(T), root, lift=200.0)
    f = F.joints_to_features(j).numpy()
    floor = 230.0 - math.log(0.5 + 1.0)  # all frames alike: min == max == 230
    np.testing.assert_allclose(f[:, 0], 950 + 200 - floor)
    local = f[:, 1:61].reshape(T, 20, 3)
    np.testing.assert_allclose(local[..., 0], np.broadcast_to(BODY_NP[1:, 0], (T, 20)), atol=1e-9)
    np.testing.assert_allclose(local[..., 2], np.broadcast_to(BODY_NP[1:, 2], (T, 20)), atol=1e-9)
    np.testing.assert_allclose(local[..., 1], np.broadcast_to(BODY_NP[1:, 1] + 200 - floor, (T, 20)))
    np.testing.assert_allclose(f[:, 61], 0, atol=1e-12)
    np.testing.assert_allclose(f[0, 62:], [0, 0])  # first frame velocity defined as 0
    np.testing.assert_allclose(f[1:, 62:], np.tile([0, v], (T - 1, 1)), atol=1e-9)
    # Facing +x instead (theta = pi/2) and walking +x: same local velocity.
    j2 = place(BODY_NP, np.full(T, math.pi / 2), root[:, ::-1].copy())
    f2 = F.joints_to_features(j2).numpy()
    np.testing.assert_allclose(f2[1:, 62:], np.tile([0, v], (T - 1, 1)), atol=1e-9)


def test_round_trip_random_batched():
    g = torch.Generator().manual_seed(0)
    j = torch.randn(3, 2, 25, 21, 3, generator=g, dtype=torch.float64) * 300
    rebuilt = F.features_to_joints(F.joints_to_features(j))
    assert rebuilt.shape == j.shape
    for idx in np.ndindex(3, 2):
        np.testing.assert_allclose(rebuilt[idx].numpy(), expected_canonical(j[idx].numpy()), atol=1e-8)
    np.testing.assert_allclose(F.canonicalize(j).numpy(), rebuilt.numpy(), atol=1e-8)


def test_turning_across_pi_wrap_fix_and_round_trip():
    """A body turning at 0.3 rad/frame through +-pi while walking a circle."""
    T, w = 40, 0.3
    theta = 2.5 + w * np.arange(T)  # crosses pi at frame 3, and again later
    root = 800 * np.stack([np.sin(theta), np.cos(theta)], axis=1)
    j = place(BODY_NP, theta, root)
    jt = torch.as_tensor(j)
    np.testing.assert_allclose(np.cos(F.heading_angles(jt).numpy()), np.cos(theta), atol=1e-9)
    f = F.joints_to_features(jt).numpy()
    # The fix: a constant turn gives a constant angular velocity, no +-2pi jumps.
    np.testing.assert_allclose(f[1:, 61], w, atol=1e-9)
    assert f[0, 61] == 0
    # TEMOS's unwrapped difference would have jumped here:
    raw = np.diff(F.heading_angles(jt).numpy())
    np.testing.assert_allclose(raw.min(), w - 2 * math.pi, atol=1e-9)
    rebuilt = F.features_to_joints(torch.as_tensor(f)).numpy()
    np.testing.assert_allclose(rebuilt, expected_canonical(j), atol=1e-7)
    # Rebuilt heading starts at 0 and integrates the wrapped velocities.
    heading = F.rebuild_motion(torch.as_tensor(f)).heading.numpy()
    np.testing.assert_allclose(heading, w * np.arange(T), atol=1e-9)


def test_wrap_angle_range():
    a = torch.tensor([math.pi, -math.pi, 3 * math.pi, 0.5, -0.5 - 4 * math.pi, 7.0])
    w = F.wrap_angle(a)
    np.testing.assert_allclose(w.numpy(), [math.pi, math.pi, math.pi, 0.5, -0.5, 7.0 - 2 * math.pi], atol=1e-6)


def test_features_invariant_to_rigid_ground_motion():
    g = torch.Generator().manual_seed(1)
    j = torch.randn(12, 21, 3, generator=g, dtype=torch.float64) * 200
    c, s = math.cos(1.1), math.sin(1.1)
    moved = j.clone()
    moved[..., 0] = j[..., 0] * c + j[..., 2] * s + 500
    moved[..., 2] = -j[..., 0] * s + j[..., 2] * c - 70
    moved[..., 1] = j[..., 1] + 123
    torch.testing.assert_close(F.joints_to_features(moved), F.joints_to_features(j))


def test_padding_at_the_end_never_changes_valid_frames():
    g = torch.Generator().manual_seed(2)
    f = torch.randn(10, 64, generator=g, dtype=torch.float64)
    padded = torch.cat([f, 1e3 * torch.randn(5, 64, generator=g, dtype=torch.float64)])
    torch.testing.assert_close(F.features_to_joints(padded)[:10], F.features_to_joints(f))


def test_gradients_flow_gradcheck():
    g = torch.Generator().manual_seed(3)
    j = (torch.randn(1, 4, 21, 3, generator=g, dtype=torch.float64) * 100).requires_grad_()
    assert torch.autograd.gradcheck(F.joints_to_features, (j,), eps=1e-6, atol=1e-5)
    f = torch.randn(2, 4, 64, generator=g, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(F.features_to_joints, (f,), eps=1e-6, atol=1e-5)


def test_bad_shapes():
    with pytest.raises(ValueError):
        F.joints_to_features(torch.zeros(5, 20, 3))
    with pytest.raises(ValueError):
        F.features_to_joints(torch.zeros(5, 63))


# ---------------------------------------------------------------- edges a wrong version passed
# F10, F11: the rebuild re-anchors heading and trajectory at frame 0, whatever frame 0 holds
def test_rebuild_ignores_frame_0_velocities():
    f = torch.zeros(3, 64, dtype=torch.float64)
    f[:, 0] = 900.0
    f[:, 61] = 0.5                               # 0.5 rad per frame, frame 0 included
    f[:, 63] = 10.0                              # 10 mm per frame forward (local z), frame 0 included
    m = F.rebuild_motion(f)
    np.testing.assert_allclose(m.heading.numpy(), [0.0, 0.5, 1.0], atol=1e-12)
    # traj[t] = sum_{s=1..t} (10 sin(theta_s), 10 cos(theta_s))
    x1, z1 = 10 * math.sin(0.5), 10 * math.cos(0.5)
    expect = [[0, 0], [x1, z1], [x1 + 10 * math.sin(1.0), z1 + 10 * math.cos(1.0)]]
    np.testing.assert_allclose(m.trajectory.numpy(), expect, atol=1e-9)
    np.testing.assert_allclose(m.root[0].numpy(), [0, 900, 0], atol=1e-12)


# F17: TEMOS's softmin uses the max over time (matters when the feet barely move in height)
def test_floor_of_a_nearly_flat_motion():
    j = np.zeros((3, 21, 3))
    j[..., 1] = 500.0
    feet = [MMM_JOINTS.index(n) for n in ("LMrot", "RMrot", "LF", "RF")]
    j[:, feet, 1] = np.array([0.0, 1.0, 2.0])[:, None]     # lowest foot 0, 1, 2 mm
    # min 0, max 2: 0 - ln(0.5 + e^-2)
    assert float(F.floor_height(torch.as_tensor(j))) == pytest.approx(-math.log(0.5 + math.exp(-2.0)), rel=1e-12)
