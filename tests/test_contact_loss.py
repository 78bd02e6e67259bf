"""The contact loss (contactprep.model.contact_loss): its presets' weights, its value on
hand-built motions computed independently, its gradient, the reference speed, and how the
trainer resolves and stores it."""
import math

import numpy as np
import pytest
import torch

from contactprep import features as feat
from contactprep import train as T
from contactprep.io import InputError
from contactprep.model import contact_loss as CL
from contactprep.model import temos as M
from contactprep.skeletons import FOOT_MMM_INDICES
from test_train import make_records, run, tiny_text_encoder

torch.set_num_threads(1)


def sliding_body(T_=12, forward=40.0, lift=20.0):
    """A rigid body sliding forward by ``forward`` mm per frame; the left toe (LF, foot
    channel 2) also rises by ``lift`` mm per frame. -> features (1, T, 64), mean, std."""
    rng = np.random.default_rng(0)
    rest = rng.normal(0, 100, (21, 3)) + np.array([0, 900, 0])
    rest[[5, 8, 11, 16], 0] = [-180, 180, -100, 100]  # shoulders / hips across x: faces +z
    rest[list(FOOT_MMM_INDICES), 1] = [40, 40, 30, 30]
    t = np.arange(T_)
    joints = np.repeat(rest[None], T_, axis=0)
    joints[..., 2] += forward * t[:, None]
    joints[:, FOOT_MMM_INDICES[2], 1] += lift * t
    f = feat.joints_to_features(torch.tensor(joints)).float()[None]
    mean, std = f[0].mean(0), f[0].std(0).clamp_min(1e-3)
    return f, mean, std


def test_presets_weights():
    p = CL.CONTACT_LOSS_PRESETS
    assert CL.DEFAULT_CONTACT_LOSS == "normalised"
    assert (p["report"].bce_weight, p["report"].velocity_weight, p["report"].power,
            p["report"].unit) == (1e-6, 1e-6, 1, "mm/frame")
    # HuMoR's train_humor.cfg: --contacts-loss 0.01 --contacts-vel-loss 0.01, the velocity
    # term a mean over the 4 joints (ours sums them: 0.01 / 4).
    assert (p["humor"].bce_weight, p["humor"].velocity_weight, p["humor"].power,
            p["humor"].unit) == (0.01, 0.0025, 2, "m/s")
    d = p["normalised"]
    assert (d.bce_weight, d.velocity_weight, d.power, d.unit, d.weighting) == (
        0.1, 0.005, 2, "reference", "detached")
    assert p["report"].weighting == p["humor"].weighting == "predicted"
    assert d.reference_speed is None  # measured on each run's training data
    s = CL.contact_loss_preset("humor", scale=3.0)
    assert (s.bce_weight, s.velocity_weight) == pytest.approx((0.03, 0.0075))
    with pytest.raises(ValueError, match="unknown contact loss"):
        CL.contact_loss_preset("nope")
    with pytest.raises(ValueError, match="reference_speed"):
        CL.contact_loss_preset("normalised").speed_factor()


def test_value_on_a_hand_built_motion():
    """Body at 40 mm/frame, LF at hypot(40, 20) mm/frame; probabilities (0.9, 0.2, 0.5, 0.7)
    on every frame; labels (1, 0, 1, 0); reference speed 0.8 m/s."""
    f, mean, std = sliding_body()
    T_ = f.shape[1]
    probs = torch.tensor([0.9, 0.2, 0.5, 0.7])
    logits = torch.logit(probs).expand(1, T_, 4).clone()
    labels = torch.tensor([1.0, 0.0, 1.0, 0.0]).expand(1, T_, 4).clone()
    mask = torch.ones(1, T_, dtype=torch.bool)
    loss = CL.contact_loss_preset("normalised", reference_speed=0.8)
    bce, vel = CL.contact_terms((f - mean) / std, logits, labels, mask, mean, std, loss)
    # BCE by hand: mean over channels of -log p (label 1) / -log(1 - p) (label 0).
    expect_bce = -(math.log(0.9) + math.log(0.8) + math.log(0.5) + math.log(0.3)) / 4
    assert bce.item() == pytest.approx(expect_bce, rel=1e-5)
    # Speeds in m/s: 40 mm per 1/12.5 s = 0.5 m/s; LF hypot(40, 20) mm per frame.
    s = np.array([0.5, 0.5, math.hypot(40, 20) * 12.5 / 1000, 0.5])
    expect_vel = float((probs.numpy() * (s / 0.8) ** 2).sum())
    assert vel.item() == pytest.approx(expect_vel, rel=1e-4)
    # The same motion through HuMoR's preset (m/s, squared) and the report's (mm/frame, |v|).
    _, vh = CL.contact_terms((f - mean) / std, logits, labels, mask, mean, std,
                             CL.CONTACT_LOSS_PRESETS["humor"])
    assert vh.item() == pytest.approx(float((probs.numpy() * s ** 2).sum()), rel=1e-4)
    _, vr = CL.contact_terms((f - mean) / std, logits, labels, mask, mean, std,
                             CL.CONTACT_LOSS_PRESETS["report"])
    assert vr.item() == pytest.approx(float((probs.numpy() * s * 80).sum()), rel=1e-4)
    # Weighted by the labels instead: channels 0 and 2.
    _, vl = CL.contact_terms((f - mean) / std, logits, labels, mask, mean, std,
                             CL.contact_loss_preset("normalised", reference_speed=0.8,
                                                    weighting="labels"))
    assert vl.item() == pytest.approx(float(((s[[0, 2]] / 0.8) ** 2).sum()), rel=1e-4)
    # The total: weights times terms of both branches.
    out = {"feats_text": (f - mean) / std, "feats_motion": (f - mean) / std,
           "contacts_text": logits, "contacts_motion": logits,
           **{k: torch.zeros(1, 8) for k in ("mu_text", "logvar_text", "mu_motion",
                                              "logvar_motion", "z_text", "z_motion")}}
    batch = {"feats": (f - mean) / std, "mask": mask, "contacts": labels}
    L = M.temos_losses(out, batch, contact_loss=loss, feature_mean=mean, feature_std=std)
    assert L["total"].item() == pytest.approx(
        2 * (loss.bce_weight * expect_bce + loss.velocity_weight * expect_vel), rel=1e-4)


def test_padding_never_enters_the_velocity_term():
    """A motion of 8 real frames padded to 12 with wild features: the velocity term equals
    the unpadded motion's. Frame 7's central difference would reach frame 8 (padding), so
    only frames 1..6 count: with any other mask the 1000 mm jumps in the padding show."""
    f, mean, std = sliding_body(T_=8)
    pad = torch.cat((f, f[:, -1:].expand(1, 4, -1) + 1000.0), 1)  # (1, 12, 64)
    probs = torch.tensor([0.9, 0.2, 0.5, 0.7])
    loss = CL.contact_loss_preset("humor")
    vel = []
    for x, n in ((f, 8), (pad, 12)):
        logits = torch.logit(probs).expand(1, n, 4).clone()
        mask = torch.arange(n)[None] < 8
        vel.append(CL.contact_terms((x - mean) / std, logits, torch.zeros(1, n, 4), mask, mean,
                                    std, loss)[1].item())
    assert vel[1] == pytest.approx(vel[0], rel=1e-6)


def test_reference_unit_makes_the_term_unit_and_rate_free():
    """Doubling every speed and the reference speed (e.g. another frame rate or unit for
    both) leaves the normalised term unchanged; HuMoR's m/s term grows 4x."""
    f1, m1, s1 = sliding_body(forward=40.0, lift=20.0)
    f2, m2, s2 = sliding_body(forward=80.0, lift=40.0)
    T_ = f1.shape[1]
    logits = torch.zeros(1, T_, 4)
    labels = torch.ones(1, T_, 4)
    mask = torch.ones(1, T_, dtype=torch.bool)
    a = CL.contact_terms((f1 - m1) / s1, logits, labels, mask, m1, s1,
                         CL.contact_loss_preset("normalised", reference_speed=0.5))[1]
    b = CL.contact_terms((f2 - m2) / s2, logits, labels, mask, m2, s2,
                         CL.contact_loss_preset("normalised", reference_speed=1.0))[1]
    assert a.item() == pytest.approx(b.item(), rel=1e-4)
    h = CL.CONTACT_LOSS_PRESETS["humor"]
    ha = CL.contact_terms((f1 - m1) / s1, logits, labels, mask, m1, s1, h)[1]
    hb = CL.contact_terms((f2 - m2) / s2, logits, labels, mask, m2, s2, h)[1]
    assert hb.item() == pytest.approx(4 * ha.item(), rel=1e-4)


def test_velocity_gradient_slows_the_predicted_contact_foot():
    """Foot channel 0 predicted in contact (p ~ 1), the others free (p ~ 0): a step down the
    velocity term's gradient (on the decoded features) lowers channel 0's speed."""
    f, mean, std = sliding_body()
    T_ = f.shape[1]
    x = ((f - mean) / std).clone().requires_grad_(True)
    logits = torch.tensor([20.0, -20.0, -20.0, -20.0]).expand(1, T_, 4).clone().requires_grad_(True)
    mask = torch.ones(1, T_, dtype=torch.bool)
    loss = CL.contact_loss_preset("normalised", reference_speed=1.0)
    _, vel = CL.contact_terms(x, logits, torch.ones(1, T_, 4), mask, mean, std, loss)
    vel.backward()
    speed0 = CL.decoded_foot_speeds(x.detach() * std + mean)[..., 0].mean()
    stepped = (x - x.grad / x.grad.norm()).detach()  # a unit step downhill
    speed1 = CL.decoded_foot_speeds(stepped * std + mean)[..., 0].mean()
    assert speed1 < 0.99 * speed0
    # Predicted weights (report, HuMoR): d vel / d logit_j = p_j (1 - p_j) (s_j / v_ref)^2 / n,
    # larger where the foot moves; detached (the default): no gradient on the head at all.
    import dataclasses

    s = CL.decoded_foot_speeds(f)[0] * CL.SPEED_UNITS["m/s"]
    for weighting, expect in (("predicted", 0.25 * s ** 2 / (T_ - 2)), ("detached", 0 * s)):
        lg = torch.zeros(1, T_, 4, requires_grad=True)
        xs = ((f - mean) / std).requires_grad_(True)
        _, v = CL.contact_terms(xs, lg, torch.ones(1, T_, 4), mask, mean, std,
                                dataclasses.replace(loss, weighting=weighting))
        v.backward()
        got = lg.grad if lg.grad is not None else torch.zeros_like(lg)
        assert torch.allclose(got[0, 1:-1], expect, rtol=1e-4), weighting
        assert (got[0, [0, -1]] == 0).all()  # no central difference there


def test_reference_foot_speed_is_the_rms_of_ground_truth_foot_speeds():
    from contactprep.data import MotionItem

    f, _, _ = sliding_body(T_=10, forward=40.0, lift=30.0)  # LF: 50 mm per frame
    item = MotionItem("a", "train", f[0], torch.ones(10, 4), ["x"])
    expect = math.sqrt((3 * 0.5 ** 2 + (50 * 12.5 / 1000) ** 2) / 4)
    assert CL.reference_foot_speed([item]) == pytest.approx(expect, rel=1e-4)
    with pytest.raises(ValueError):
        CL.reference_foot_speed([MotionItem("b", "train", f[0, :2], torch.ones(2, 4), ["x"])])


def test_resolve_contact_loss():
    from contactprep.data import MotionItem

    f, _, _ = sliding_body(T_=10, lift=0.0)  # every foot at 0.5 m/s
    items = [MotionItem("a", "train", f[0], torch.ones(10, 4), ["x"])]
    loss = T.resolve_contact_loss("normalised", 1.0, items)
    assert loss.reference_speed == pytest.approx(0.5, rel=1e-4)
    assert T.resolve_contact_loss("normalised", 0.0, items) is None  # plain TEMOS
    twice = T.resolve_contact_loss("humor", 2.0, items)
    assert (twice.bce_weight, twice.velocity_weight) == pytest.approx((0.02, 0.005))
    # Resuming keeps the checkpoint's reference speed.
    kept = T.resolve_contact_loss("normalised", 1.0, items, {"reference_speed": 0.7})
    assert kept.reference_speed == 0.7
    # A spec: the preset with fields changed, then scaled; the reference speed still measured.
    spec = T.resolve_contact_loss("normalised:velocity_weight=0.02,trajectory_gradient=0", 2.0, items)
    assert (spec.bce_weight, spec.velocity_weight, spec.trajectory_gradient) == (0.2, 0.04, False)
    assert spec.reference_speed == pytest.approx(0.5, rel=1e-4) and spec.power == 2


@pytest.mark.parametrize("spec, message", [
    ("nope", "unknown contact loss 'nope'"),
    ("normalised:foo=1", "'foo=1' is not field=value"),
    ("normalised:velocity_weight", "'velocity_weight' is not field=value"),
    ("normalised:reference_speed=1", "'reference_speed=1' is not field=value"),
    ("normalised:power=x", "'x' is not a value for power"),
    ("normalised:trajectory_gradient=maybe", "'maybe' is not a value for trajectory_gradient"),
    ("normalised:power=3", "power must be 1 or 2"),
    ("normalised:bce_weight=-1", "bce_weight must be a finite number >= 0, got -1"),
    # NaN passes a "< 0" test; both NaN would even read as "no loss" and train plain TEMOS
    ("normalised:velocity_weight=nan", "velocity_weight must be a finite number >= 0, got nan"),
    ("normalised:bce_weight=inf", "bce_weight must be a finite number >= 0, got inf"),
    ("humor:unit=furlongs", "unit 'furlongs' is not one of"),
])
def test_contact_loss_spec_errors_name_the_problem(spec, message):
    with pytest.raises(ValueError, match=message):
        CL.contact_loss_from_spec(spec)


@pytest.mark.parametrize("settings, message", [
    ({"contact_weight": math.nan}, "contact_weight must be a finite number"),
    ({"contact_weight": math.inf}, "contact_weight must be a finite number"),
    ({"lr": math.nan}, "lr must be a finite number > 0"),
    ({"lr": 0.0}, "lr must be a finite number > 0"),
])
def test_train_config_refuses_non_finite_settings(settings, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        T.TrainConfig(out_dir=tmp_path / "run", **settings)
    assert not (tmp_path / "run").exists()


def test_contact_loss_spec_values():
    f = CL.contact_loss_from_spec
    assert f("report") == CL.CONTACT_LOSS_PRESETS["report"]
    assert f("humor", scale=2.0) == CL.contact_loss_preset("humor", scale=2.0)
    got = f("humor:power=1,unit=mm/frame,weighting=labels, trajectory_gradient = false")
    assert (got.power, got.unit, got.weighting, got.trajectory_gradient) == (1, "mm/frame", "labels", False)
    assert f("normalised:trajectory_gradient=TRUE").trajectory_gradient is True


@pytest.fixture(scope="module")
def text_dir(tmp_path_factory):
    return tiny_text_encoder(tmp_path_factory.mktemp("tinybert"))


def test_checkpoint_stores_the_loss_and_old_ones_load_or_are_refused(text_dir, tmp_path):
    records = make_records()
    s = run(records, tmp_path / "r", text_dir, max_steps=2, contact_loss="humor", contact_weight=2.0)
    ck = torch.load(tmp_path / "r" / "last.pt", weights_only=True)
    assert ck["config"]["contact_weight"] == 2.0
    assert ck["config"]["contact_loss"] == CL.contact_loss_preset("humor", scale=2.0).to_dict()
    run(records, tmp_path / "d", text_dir, max_steps=2)
    ref = torch.load(tmp_path / "d" / "last.pt", weights_only=True)["config"]["contact_loss"]
    assert ref["name"] == "normalised" and ref["reference_speed"] > 0
    assert "contact loss 'normalised'" in (tmp_path / "d" / "train.log").read_text()
    run(records, tmp_path / "o", text_dir, max_steps=2, contact_loss="normalised:trajectory_gradient=0")
    stored = torch.load(tmp_path / "o" / "last.pt", weights_only=True)["config"]["contact_loss"]
    assert stored["trajectory_gradient"] is False and stored["velocity_weight"] == ref["velocity_weight"]
    assert "feet, not body" in (tmp_path / "o" / "train.log").read_text()
    # A checkpoint of the previous format (contact_weight 1e-6, contact_velocity_unit, no
    # contact_loss) still loads for evaluation and generation ...
    old = dict(ck)
    old["config"] = {k: v for k, v in ck["config"].items() if k != "contact_loss"}
    old["config"].update(contact_weight=1e-6, contact_velocity_unit="m/s")
    torch.save(old, tmp_path / "r" / "last.pt")
    model, _ = T.load_checkpoint(tmp_path / "r" / "last.pt")
    assert model.cfg.n_contacts == 4
    # ... and is refused for resuming, naming what differs.
    with pytest.raises(InputError, match="contact_loss: None.*predates --contact-loss"):
        run(records, tmp_path / "r", text_dir, max_steps=4, contact_loss="humor",
            contact_weight=2.0, resume=True)
    assert s["steps"] == 2



def test_train_help_names_the_presets():
    from click.testing import CliRunner

    from contactprep.cli.train import command

    out = CliRunner().invoke(command, ["--help"], terminal_width=200).output
    assert "--contact-loss [humor|normalised|report][:FIELD=VALUE,...]" in out
    assert "[default: normalised]" in out
    assert "Multiplies both weights of --contact-loss; 0 trains plain TEMOS" in out
    bad = CliRunner().invoke(command, ["--shards", ".", "--out", "x", "--contact-loss", "normalised:foo=1"])
    assert bad.exit_code == 2 and "Invalid value for '--contact-loss'" in bad.output
    assert "'foo=1' is not field=value" in bad.output


def test_trajectory_gradient_off_leaves_the_body_alone():
    """trajectory_gradient=False: the same velocity term (value unchanged), but no gradient
    reaches the trajectory features (heading and ground velocity, the last 3), so it can
    only move the foot against the body; True: it reaches them too (it could slow the body)."""
    import dataclasses

    f, _, _ = sliding_body()
    T_ = f.shape[1]
    mean, std = torch.zeros(64), torch.ones(64)  # gradients on the features themselves
    mask = torch.ones(1, T_, dtype=torch.bool)
    logits = torch.tensor([20.0, -20.0, -20.0, -20.0]).expand(1, T_, 4)
    base = CL.contact_loss_preset("normalised", reference_speed=1.0)
    values, grads = {}, {}
    for on in (True, False):
        x = f.clone().requires_grad_(True)
        _, vel = CL.contact_terms(x, logits, torch.ones(1, T_, 4), mask, mean, std,
                                  dataclasses.replace(base, trajectory_gradient=on))
        vel.backward()
        values[on], grads[on] = vel.detach(), x.grad[0]
    assert values[False] == values[True] and values[True] > 0
    traj = slice(feat.VEL_ANGLE, feat.N_FEATURES)
    assert (grads[False][:, traj] == 0).all() and grads[True][:, traj].abs().max() > 1e-3
    local = slice(0, feat.VEL_ANGLE)  # root height and local joints: the same gradient
    torch.testing.assert_close(grads[False][:, local], grads[True][:, local], rtol=0, atol=0)
    assert grads[False][:, local].abs().max() > 1e-4  # and it does move the foot
    assert dataclasses.replace(base, trajectory_gradient=False).to_dict()["trajectory_gradient"] is False


def test_describe_names_a_loss_that_leaves_the_body_alone():
    import dataclasses

    loss = CL.contact_loss_preset("normalised", reference_speed=1.25)
    text = T.describe_contact_loss(loss)
    assert text == ("contact loss 'normalised': 0.1 x BCE + 0.005 x sum_j p_j (foot speed / "
                    "1.250 m/s (the training set's RMS foot speed))^2")
    off = T.describe_contact_loss(dataclasses.replace(loss, trajectory_gradient=False))
    assert off == text + " (no gradient on the trajectory: feet, not body)"


# ---------------------------------------------------------------- edges a wrong version passed
def test_label_weights_line_up_with_their_frames():
    """Body at 40 mm/frame = 0.5 m/s on every foot; label 1 on channel 0, frames 0-5 only, of
    12. Frames 1..10 have a central difference; 5 of them (1-5) are labelled:
    vel = 5 / 10 * (0.5 / 0.8)^2 = 0.1953125."""
    f, mean, std = sliding_body(T_=12, lift=0.0)
    labels = torch.zeros(1, 12, 4)
    labels[0, :6, 0] = 1.0
    mask = torch.ones(1, 12, dtype=torch.bool)
    loss = CL.contact_loss_preset("normalised", reference_speed=0.8, weighting="labels")
    _, vel = CL.contact_terms((f - mean) / std, torch.zeros(1, 12, 4), labels, mask, mean, std, loss)
    assert vel.item() == pytest.approx(0.5 * (0.5 / 0.8) ** 2, rel=1e-4)


def test_padding_never_enters_the_bce():
    f, mean, std = sliding_body(T_=8)
    pad = torch.cat((f, f[:, -1:].expand(1, 4, -1)), 1)
    probs = torch.tensor([0.9, 0.2, 0.5, 0.7])
    logits = torch.cat((torch.logit(probs).expand(1, 8, 4), torch.zeros(1, 4, 4)), 1)
    labels = torch.cat((torch.tensor([1.0, 0.0, 1.0, 0.0]).expand(1, 8, 4), torch.zeros(1, 4, 4)), 1)
    mask = torch.arange(12)[None] < 8
    bce, _ = CL.contact_terms((pad - mean) / std, logits, labels, mask, mean, std,
                              CL.CONTACT_LOSS_PRESETS["humor"])
    expect = -(math.log(0.9) + math.log(0.8) + math.log(0.5) + math.log(0.3)) / 4   # 0.556405
    assert bce.item() == pytest.approx(expect, rel=1e-5)


def test_a_bce_only_loss_is_still_a_loss():
    loss = CL.contact_loss_from_spec("humor:velocity_weight=0")
    assert loss.active and loss.bce_weight == 0.01
    assert CL.contact_loss_from_spec("humor:bce_weight=0").active
    assert not CL.contact_loss_from_spec("humor:bce_weight=0,velocity_weight=0").active


def test_the_preset_name_is_not_a_field_to_set():
    with pytest.raises(ValueError, match="'name=report' is not field=value"):
        CL.contact_loss_from_spec("normalised:name=report")
