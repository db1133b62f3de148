"""The policy's braking layer: the daemon's braking rule applied along the policy's own range
rays, a fixed (not learned) last layer that a policy is trained and exported with.

A Gaussian policy that steers well still flew at full speed into what its rays had seen
ahead: contact penalties, crash mode, a time-to-contact cost and a lower discount all left
many drone-episodes touching something (models/dtppo-window/README.md). This layer makes the
speed toward each echo one the airframe can still stop from, and the policy learns to steer
on top of it (`train --brake`), so what it was trained with is what flies: the layer is part
of model.onnx, and a split model's runtime applies its twin in Rust after the heads
(src/policy/brake.rs: as graph nodes it is many small ones run one after another, each
paying tract's per-node cost), which the golden fixture checks against this file.

The rule is the daemon's obstacle shield's (`Brake` in sitl/src/rules/brake.rs, with its
default `SafetyConfig`): toward a surface `gap` metres beyond the keep-out distance the
drone may close no faster than the speed from which it still stops, reacting for
`reaction` s and braking at `accel`, minus the lead its autopilot's first-order lag
(`response` s) needs; inside the keep-out it backs out at gap / `horizon`. The shield reads
the surfaces from the map; this layer reads them from the rays (ray k points k * 360 / K
degrees clockwise from north), so it needs no map and runs wherever the policy runs.

The rays are horizontal, so the same rule also holds the vertical speed off the floor and
the ceiling of the altitude band the policy was trained in (the generated scenes' 2-20 m,
the ego token's altitude): a policy braked along its rays alone still touched the ceiling in
forest.
That band is an assumption the exported graph carries; the daemon's geofence should be no
wider (docs/daemon.md).

With `separation` (`train --brake-drones`) it also applies the shield's rule for other
drones first, read from the step's neighbour tokens: judged from where both will be one
autopilot lag (`lead` s) ahead, neither closes on the other faster than half the gap beyond
`separation` per `horizon` (every drone runs the same layer, so each takes half). The rays
do not see drones, so the ray brake alone leaves drone contacts to the policy.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import nn

# The daemon's defaults (SafetyConfig): airframe radius 0.3 m plus obstacle_margin 0.6 m,
# brake_accel, reaction_s, response_s, horizon_s.
KEEP, ACCEL, REACTION, RESPONSE, HORIZON = 0.9, 3.0, 0.4, 0.45, 1.0
# The altitude band of every generated scene (sitl's Arena::default: floor, ceiling, m).
FLOOR, CEILING = 2.0, 20.0
# The daemon's drone keep-out (SafetyConfig::min_separation, centre to centre, m) and the
# lead it judges separation from (safety::LAG_S, s).
SEPARATION, LEAD = 1.5, 0.5


def unbraked(action: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """The identity, for policies trained without the braking layer."""
    return action


def of_args(layout: dict, a: dict) -> Optional["Brake"]:
    """The layer a run's arguments (`train.Args` as a dict) fly through, or None."""
    if not a.get("brake"):
        return None
    return Brake(layout, separation=SEPARATION if a.get("brake_drones") else None)


def field(layout: dict, name: str) -> slice:
    f = next(f for f in layout["fields"] if f["name"] == name)
    return slice(f["offset"], f["offset"] + f["len"])


class Brake(nn.Module):
    """(action [B, 3] in any range, the step's raw tokens [B, 1+n, D]) -> action [B, 3] in
    [-1, 1] whose velocity respects the braking rule toward every ray's echo, the floor and
    the ceiling, and with `separation` the shield's rule toward every neighbour token."""

    def __init__(self, layout: dict, keep: float = KEEP, accel: float = ACCEL, reaction: float = REACTION,
                 response: float = RESPONSE, horizon: float = HORIZON, separation: Optional[float] = None,
                 lead: float = LEAD):
        super().__init__()
        self.valid, self.rel_pos = field(layout, "valid"), field(layout, "rel_pos")
        self.separation, self.lead = separation, lead
        k = layout["rays"]
        angles = torch.arange(k, dtype=torch.float64) * 2 * math.pi / k
        self.register_buffer("dirs", torch.stack([angles.cos(), angles.sin()], 1).float(), persistent=False)
        self.ranges, self.vel, self.alt = field(layout, "ranges"), field(layout, "vel"), field(layout, "altitude")
        self.vmax_h, self.vmax_v = float(layout["max_speed_h"]), float(layout["max_speed_v"])
        self.keep, self.accel, self.reaction, self.response, self.horizon = keep, accel, reaction, response, horizon

    def allowed(self, gap: torch.Tensor, closing: torch.Tensor) -> torch.Tensor:
        """The largest approach setpoint (m/s) toward a surface `gap` m beyond the keep-out,
        for a drone already closing at `closing` m/s (the core's `rules::Brake::allowed`)."""
        at = self.accel * self.reaction
        safe = -at + torch.sqrt(at * at + 2.0 * self.accel * gap.clamp(min=0.0))
        slope = self.accel / (safe + at)
        outside = safe - self.response * slope * closing.clamp(min=0.0)
        return torch.where(gap > 0.0, outside, gap / self.horizon)

    def cap(self, v: torch.Tensor) -> torch.Tensor:
        """The environment caps the horizontal norm (diagonals no faster than straight moves)."""
        norm = v.norm(dim=-1, keepdim=True)
        return v * torch.where(norm > self.vmax_h, self.vmax_h / norm.clamp(min=1e-6), torch.ones_like(norm))

    def apart(self, v: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """The shield's cooperative separation rule (`rules::Separation`, as the shield's
        `filter` applies it) on the velocity setpoint v [B, 3] toward each neighbour token
        [B, n, D]."""
        h = self.horizon
        rel = neighbours[..., self.rel_pos] + neighbours[..., self.vel] * self.lead
        dist = rel.norm(dim=-1)
        near = (neighbours[..., self.valid][..., 0] > 0.5) & (dist > 1e-3) \
            & (dist <= self.separation + 2.0 * self.vmax_h * h)
        n = rel / dist.clamp(min=1e-3).unsqueeze(-1)
        # A neighbour out of reach allows any speed toward it: the same as masking its
        # correction, one node fewer per neighbour in the exported graph.
        allowed = torch.where(near, 0.5 * (dist - self.separation) / h, torch.full_like(dist, 1e9))
        # One neighbour after another (each correction sees the last), on slices cut once
        # (a graph node per slice costs a runtime as much as the arithmetic here), dot
        # products as a product and a sum: a batched [1, 3] x [3, 1] matmul per drone is what
        # a runtime does worst at these sizes.
        for nj, aj in zip(n.unbind(1), allowed.split(1, 1)):
            v = v - torch.relu((v * nj).sum(-1, keepdim=True) - aj) * nj
        return v

    def forward(self, action: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        a, ego = action.clamp(-1.0, 1.0), step[:, 0]
        # Cap first, so what is braked is what would be flown.
        v = self.cap(a[:, :2] * self.vmax_h)
        vz = a[:, 2] * self.vmax_v
        if self.separation is not None:
            # Drones first, like the shield; its corrections may add speed, the limits hold.
            v3 = self.apart(torch.cat([v, vz.unsqueeze(-1)], -1), step[:, 1:])
            v, vz = self.cap(v3[:, :2]), v3[:, 2].clamp(-self.vmax_v, self.vmax_v)
        vel, ranges, alt = ego[:, self.vel], ego[:, self.ranges], ego[:, self.alt]
        # NED: z is down. Toward the ceiling is -z, toward the floor +z.
        gaps = torch.cat([ranges, CEILING - alt, alt - FLOOR], 1) - self.keep
        closing = torch.cat([vel[:, :2] @ self.dirs.T, -vel[:, 2:], vel[:, 2:]], 1)
        # What each surface allows depends only on its gap and the current velocity: every
        # ray's, the ceiling's and the floor's at once (a few graph nodes instead of a dozen
        # per surface, which a runtime pays for each tick).
        allowed = self.allowed(gaps, closing)
        # Then one ray after another, like the shield's surfaces: each removes only the
        # approach toward its own echo that exceeds what it allows (columns cut once: a ray
        # is five graph nodes).
        for k, ak in enumerate(allowed[:, :-2].split(1, 1)):
            d = self.dirs[k]
            v = v - torch.relu(v @ d.unsqueeze(1) - ak) * d
        # vz + relu(-vz - up) is max(vz, -up), and vz - relu(vz - down) is min(vz, down).
        vz = torch.minimum(torch.maximum(vz, -allowed[:, -2]), allowed[:, -1])
        return torch.cat([(v / self.vmax_h).clamp(-1.0, 1.0), (vz / self.vmax_v).clamp(-1.0, 1.0).unsqueeze(-1)], -1)
