"""The take's body shape fitted to its markers (the feed-forward solve's shape step).

The network's shape is the mean of its per-frame answers, shrunk towards the mean body (its
L_beta prior); a body too small leaves the markers hovering over the skin (their attachments then
take the gap as standoff), one too tall puts the feet through the floor. `fit_shape` moves the
take's betas and each sampled frame's root translation so that the attached markers (fixed spots
on the body, the layout's standoff) land on the observed ones, the poses held: Adam on a robust
distance over a sample of frames, a weak prior keeping the betas in the model's range.
"""

from __future__ import annotations

import numpy as np
import torch

from .attachments import Attachments, fitted_markers
from .body import SolveBody

__all__ = ["fit_shape"]


def fit_shape(
    body: SolveBody,
    quats: torch.Tensor,
    trans: torch.Tensor,
    betas: torch.Tensor,
    markers: torch.Tensor,
    valid: torch.Tensor,
    attachments: Attachments,
    *,
    frames: int = 96,
    steps: int = 80,
    learning_rate: float = 0.05,
    robust_scale: float = 0.02,
    prior: float = 3e-3,
    standoff_slack: float = 0.005,
) -> torch.Tensor:
    """The take's betas (B,) refitted with the poses held (see the module docstring).

    Args:
        quats: (N, J, 4) local rotations; trans: (N, 3) [m]; betas: (B,) start.
        markers: (N, M, 3) observed [m]; valid: (N, M) the markers to fit.
        attachments: where each marker sits (its standoff included).
        frames: frames sampled evenly over the take (those with the most valid markers of each
            stretch); steps / learning_rate: the Adam run; robust_scale: c of c log(1 + d / c) [m];
        prior: weight of the mean squared beta (on the demo take 3e-3 brings the betas from 0.49
            to 0.38 of the truth, 1e-4 to 0.57: the components the markers barely show drift).
        standoff_slack: how much further off the skin than the layout says a marker may sit here [m].
    """
    N = quats.shape[0]
    counts = valid.sum(1).numpy()
    edges = np.linspace(0, N, min(frames, N) + 1).round().astype(int)
    picks = np.unique([a + int(np.argmax(counts[a:b])) for a, b in zip(edges[:-1], edges[1:]) if b > a])
    picks = picks[counts[picks] >= 3]
    if picks.size == 0:
        return betas
    q, t0, obs, val = quats[picks], trans[picks], markers[picks], valid[picks].to(markers.dtype)
    # the layout's standoff, not the take's calibrated one: that one may have taken up the gap
    # that a too-small body leaves (a marker base sits on the skin)
    layout_distance = body.distance_from_skin.to(attachments.distance.dtype)
    attachments = Attachments(attachments.triangles, attachments.barycentric, torch.minimum(attachments.distance, layout_distance + standoff_slack))
    delta = torch.zeros_like(betas, requires_grad=True)
    shift = torch.zeros_like(t0, requires_grad=True)
    opt = torch.optim.Adam([delta, shift], lr=learning_rate)
    count = val.sum().clamp_min(1.0)
    n = q.shape[0]
    for step in range(steps):
        for group in opt.param_groups:  # the translation moves in metres: a tenth of the step
            group["lr"] = learning_rate * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * step / steps)))
        b = betas + delta
        posed = body.pose(q, b.expand(n, -1), t0 + 0.1 * shift)
        d = (fitted_markers(body, b, posed, attachments) - obs).norm(dim=-1)
        loss = (robust_scale * torch.log1p(d / robust_scale) * val).sum() / count + prior * b.square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return (betas + delta).detach()
