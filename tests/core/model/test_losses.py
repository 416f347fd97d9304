from __future__ import annotations

import torch

from tedi_core.data.features import FeatureLayout, encode
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.rotations import matrix_to_6d, rotation_about_y, sixd_to_matrix
from tedi_core.model.losses import TediLoss
from tests.helpers.synthetic import synthetic_clip


def batch() -> tuple[TediLoss, torch.Tensor]:
    motion = synthetic_clip(frames=32, fps=30.0, seed=0)
    contacts = torch.zeros(32, 4, dtype=torch.float64)
    contacts[:, 0] = 1.0  # the left heel says planted all along
    feats = encode(motion, contacts).float()
    norm = Normalizer.fit([feats])
    loss = TediLoss(motion.skeleton, norm, fps=30.0)
    return loss, norm.normalize(feats).T.unsqueeze(0)  # (1, C, K)


def test_perfect_prediction_has_zero_reconstruction_and_fk_loss() -> None:
    loss, x0 = batch()
    terms = loss(x0.clone(), x0)
    assert float(terms.recon) == 0.0 and float(terms.fk) == 0.0


def test_foot_loss_is_the_speed_of_feet_labelled_planted() -> None:
    loss, x0 = batch()
    moving = loss(x0, x0).foot  # the synthetic root walks forward: the "planted" foot slides
    layout = FeatureLayout(7)
    still = x0.clone()
    raw = loss.normalizer.denormalize(still.transpose(1, 2))
    raw[..., layout.root_xz] = 0.0  # stop the root and freeze the pose: no foot moves
    raw[..., layout.root_height] = raw[:, :1, layout.root_height]
    raw[..., layout.rotations] = raw[:, :1, layout.rotations]
    frozen = loss(loss.normalizer.normalize(raw).transpose(1, 2), x0).foot
    assert float(moving) > 0.1 and float(frozen) < 1e-4


def test_losses_are_weighted_into_the_total_and_differentiable() -> None:
    loss, x0 = batch()
    pred = (x0 + 0.1 * torch.randn_like(x0)).requires_grad_()
    terms = loss(pred, x0)
    expected = 0.8 * terms.recon + 0.1 * terms.fk + 0.1 * terms.foot
    torch.testing.assert_close(terms.total, expected)
    terms.total.backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def test_velocity_loss_charges_jitter_and_not_a_steady_offset() -> None:
    loss, x0 = batch()
    layout = FeatureLayout(7)
    raw = loss.normalizer.denormalize(x0.transpose(1, 2))
    knee = layout.rotations.start + 6 * 2  # one joint's 6D rotation channels
    steady, jitter = raw.clone(), raw.clone()
    steady[..., knee : knee + 6] += 0.05  # the same pose error on every frame
    sign = torch.tensor([1.0, -1.0]).repeat(16)[None, :, None]  # +, -, +, ... over the frames
    jitter[..., knee : knee + 6] += 0.05 * sign
    terms = [loss(loss.normalizer.normalize(f).transpose(1, 2), x0) for f in (steady, jitter)]
    assert float(terms[0].fk) > 1e-4 and float(terms[1].fk) > 1e-4  # both are off the pose
    # a steady pose error moves only as much as the pose it sits on; jitter moves every frame
    assert float(terms[1].vel) > 20 * float(terms[0].vel)


def test_the_velocity_weight_enters_the_total() -> None:
    loss, x0 = batch()
    weighted = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_vel=2.0)
    pred = x0 + 0.1 * torch.randn_like(x0)
    terms = weighted(pred, x0)
    expected = 0.8 * terms.recon + 0.1 * terms.fk + 0.1 * terms.foot + 2.0 * terms.vel
    torch.testing.assert_close(terms.total, expected)
    assert float(terms.vel) > 0


def test_speed_loss_charges_a_shrunk_step_and_a_crab_step_not_a_turned_one() -> None:
    loss, x0 = batch()
    speedy = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_speed=1.0)
    raw = speedy.normalizer.denormalize(x0.transpose(1, 2))
    shrunk = raw.clone()
    shrunk[..., FeatureLayout(7).root_xz] *= 0.5  # the same direction, half the ground covered
    quarter = torch.full((32,), torch.pi / 2)
    turned = _yawed(speedy, x0, quarter)  # the whole walk 90 degrees off: body and path
    crab = _yawed(speedy, x0, quarter, body=False)  # the path turned, the body facing as before
    preds = [speedy.normalizer.normalize(shrunk).transpose(1, 2), turned, crab]
    terms = [speedy(pred, x0) for pred in preds]
    assert float(terms[1].recon) > float(terms[0].recon)  # the turn is the larger feature error
    assert float(terms[0].speed) > 0.05 and float(terms[1].speed) < 1e-4  # pace, not direction
    assert float(terms[2].speed) > 0.05  # but going sideways at the data's pace is charged


def test_the_speed_weight_enters_the_total_and_is_differentiable_at_rest() -> None:
    loss, x0 = batch()
    weighted = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_speed=0.5)
    raw = loss.normalizer.denormalize(x0.transpose(1, 2))
    raw[..., FeatureLayout(7).root_xz] = 0.0  # a root at rest: |v| has no gradient at 0 itself
    pred = loss.normalizer.normalize(raw).transpose(1, 2).clone().requires_grad_()
    terms = weighted(pred, x0)
    expected = 0.8 * terms.recon + 0.1 * terms.fk + 0.1 * terms.foot + 0.5 * terms.speed
    torch.testing.assert_close(terms.total, expected)
    terms.total.backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def _yawed(
    loss: TediLoss, x0: torch.Tensor, angles: torch.Tensor, body: bool = True, path: bool = True
) -> torch.Tensor:
    """x0 with the body (its root rotation) and its path (the root's displacements) turned
    about the vertical by `angles` (K,) radians per frame."""
    raw = loss.normalizer.denormalize(x0.transpose(1, 2))
    layout = FeatureLayout(7)
    turn = rotation_about_y(angles.double()).float()  # (K, 3, 3)
    if body:
        root = layout.joint(0)
        raw[..., root] = matrix_to_6d(turn @ sixd_to_matrix(raw[..., root]))
    if path:
        d = raw[..., layout.root_xz]
        step = torch.stack([d[..., 0], torch.zeros_like(d[..., 0]), d[..., 1]], dim=-1)
        step = (turn @ step.unsqueeze(-1)).squeeze(-1)
        raw[..., layout.root_xz] = step[..., [0, 2]]
    return loss.normalizer.normalize(raw).transpose(1, 2)


def test_turn_loss_charges_a_swaying_heading_and_the_speed_loss_does_not() -> None:
    loss, x0 = batch()
    both = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_speed=1.0, w_turn=1.0)
    raw = both.normalizer.denormalize(x0.transpose(1, 2))
    raw[..., FeatureLayout(7).root_xz] = 0.0  # limbs moving on the spot: no path to turn
    x0 = both.normalizer.normalize(raw).transpose(1, 2)
    turned = both(_yawed(both, x0, torch.full((32,), 0.7)), x0)  # faces 40 degrees off
    sway = 0.3 * torch.tensor([1.0, -1.0]).repeat(16)  # 17 degrees left, right, left, ...
    swaying = both(_yawed(both, x0, sway), x0)
    assert float(turned.fk) > 1e-3 and float(swaying.fk) > 1e-3  # both are off the pose
    assert float(turned.turn) < 1e-4  # a steady heading turns at the data's rate
    assert float(swaying.turn) > 10.0  # 0.6 rad a frame, 18 rad/s
    # in the body's own frame the limbs move as in the data: swaying earns no joint speed
    assert float(swaying.speed) < 1e-3 and float(turned.speed) < 1e-3


def test_the_turn_weight_enters_the_total_and_is_differentiable() -> None:
    loss, x0 = batch()
    weighted = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_turn=0.5)
    pred = _yawed(weighted, x0, 0.1 * torch.randn(32)).detach().requires_grad_()
    terms = weighted(pred, x0)
    expected = 0.8 * terms.recon + 0.1 * terms.fk + 0.1 * terms.foot + 0.5 * terms.turn
    torch.testing.assert_close(terms.total, expected)
    terms.total.backward()
    assert float(terms.turn.detach()) > 0
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def test_the_turn_term_weighs_each_frame_step_by_how_clean_its_inputs_were() -> None:
    loss, x0 = batch()
    turny = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_turn=1.0)
    pred = _yawed(turny, x0, 0.3 * torch.tensor([1.0, -1.0]).repeat(16))
    full = turny(pred, x0).turn
    clean = torch.ones(1, 32)
    clean[:, 16:] = 0.0  # the second half's inputs were pure noise
    halved = turny(pred, x0, clean).turn  # 15 steps weigh 1, one 0.5, the other 15 nothing
    torch.testing.assert_close(halved, full * 15.5 / 31, rtol=1e-4, atol=1e-6)
    assert float(turny(pred, x0, torch.zeros(1, 32)).turn) == 0.0


def test_the_speed_term_charges_a_root_that_zigzags_over_the_path_length_of_the_data() -> None:
    loss, x0 = batch()
    speedy = TediLoss(loss.skeleton, loss.normalizer, fps=30.0, w_speed=1.0)
    raw = speedy.normalizer.denormalize(x0.transpose(1, 2))
    xz = FeatureLayout(7).root_xz
    zigzag = raw.clone()
    step = raw[..., xz].norm(dim=-1)  # (1, K) the data's per-frame step lengths
    side = torch.tensor([1.0, -1.0]).repeat(16)[None, :]  # left, right, left, ... each frame
    zigzag[..., xz.start] = 0.0
    zigzag[..., xz.start + 1] = step * side  # every step as long as the data's, going nowhere
    terms = speedy(speedy.normalizer.normalize(zigzag).transpose(1, 2), x0)
    # the zigzag's frame-to-frame path is as long as the data's, but it covers no ground
    assert float(terms.speed) > 0.25 * float(step.mean()) * 30.0 / loss.skeleton.size()
