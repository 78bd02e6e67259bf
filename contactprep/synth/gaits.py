"""Motion plans, one planner per kind, continuous in time.

A :class:`Plan` fixes, as functions of time: for each foot a sequence of stances
(:class:`~contactprep.synth.feet.Stance`) and the swings between them, a pelvis trajectory
(ground position, heading, nominal height, lean/roll/twist), and the upper body (spine twist
countering the pelvis, arm swing opposite to the legs, elbows, head). The plan depends only on
the random generator's state, the kind and the duration, never on the frame rate: the same
seed at 30, 60, 100 or 120 fps is the same motion, so contact labels of different rates can be
compared on a common time grid.

Kinds (``KINDS``), with their randomised parameters:

- ``walk``: cyclic gait, 0.95-1.45 m/s, cycle 1.2-1.0 s (quicker strides at higher speed,
  +-2 %), 60-64% stance, heel strike (6-10 degrees), push-off to 22-32 degrees, straight or
  gently curving path;
- ``walk_backwards``: a slower walk (0.65x) played backwards in time (toe-first landings);
- ``run``: 2.6-3.6 m/s, cycle 0.78-0.66 s (as the walk's), 36-40% stance with flight
  phases, forefoot strike, high swing;
- ``jump``: crouch, two-footed push-off, ballistic flight, toe-first landing, in place or
  0.3-0.7 m forward;
- ``stand``: feet planted throughout; sway, breathing, and either still, looking around or
  shifting weight;
- ``turn``: 90-180 degrees on the spot in small flat-footed steps, leading with the foot on
  the turning side;
- ``kick``: a forward kick (leg raised 45-80 degrees) while the other foot stays planted;
- ``crouch``: squat, or "sit on an invisible chair", and stand up, once or twice, feet planted.

Walks and runs start in step: the first left heel strike falls 5-15 % of a cycle into the
motion (a spread of about one frame at 12.5 fps; walking backwards: the reverse of the last
one), as in recordings that start with the first step, so a motion's text says when its
feet are planted (speed and cadence still vary). At a random phase the contacts of a text
would be unpredictable, and a generator's foot-sliding score (CWV, weighted by the
reference's labels) would measure the phase more than the sliding.

Every planner draws its parameters from ``rng`` in a fixed order; changing that order changes
every synthetic universe.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from contactprep.synth.feet import PushOff, Stance, Strike
from contactprep.synth.legs import Skeleton
from contactprep.synth.rotations import ground_dirs, keyframes, rot


@dataclass(frozen=True)
class Pelvis:
    """The pelvis at times ``t (T,)``: world ground position and rest-frame tilts."""

    xy: np.ndarray       # (T, 2) metres
    heading: np.ndarray  # (T,) rad
    z: np.ndarray        # (T,) nominal height (lowered later where a planted foot needs it)
    yaw: np.ndarray      # (T,) twist
    lean: np.ndarray     # (T,) forward lean
    roll: np.ndarray     # (T,)


@dataclass(frozen=True)
class Kick:
    """The kicking leg (0 left, 1 right) and its elevation at the top of the kick (rad)."""

    side: int
    height: float


@dataclass(frozen=True)
class Plan:
    """A motion in continuous time.

    ``pelvis(t, limit_at)`` -> :class:`Pelvis`, where ``limit_at(times)`` gives the highest
    pelvis height keeping the planted feet within reach (the jump plans its flight with it);
    ``upper(t, pelvis)`` -> ``{joint: (T, 3, 3)}`` local rotations of spine, head and arms;
    ``time_map(t)``: the plan's time at motion time ``t`` (walking backwards plays a walk in
    reverse); ``info``: the facts the descriptions use (speed, turn angle, ...);
    ``follow_limit``: the pelvis comes down to the reach limit at a bounded speed (False where
    ``pelvis`` plans its height against ``limit_at`` itself, as the jump's ballistic flight).
    """

    feet: list                         # [left, right] lists of Stance
    pelvis: Callable
    upper: Callable
    info: dict
    time_map: Optional[Callable] = None
    kick: Optional[Kick] = None
    follow_limit: bool = True


def upper_body(t, *, arm_l=0.0, arm_r=0.0, down=np.radians(76), elbow_l=0.2, elbow_r=0.2,
               lean=0.0, yaw=0.0, head_yaw=0.0, head_pitch=0.0) -> dict:
    """Local rotations of the spine, head and arms ``{joint: (T, 3, 3)}``.

    ``arm_*``: forward swing of each arm (rad), ``down``: arms lowered from the T-pose,
    ``elbow_*``: elbow flexion, ``lean``: forward lean of the spine, ``yaw``: spine twist.
    """
    n = len(t)
    b = lambda v: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))  # noqa: E731
    spine = rot(1, b(yaw) / 3) @ rot(0, b(lean) / 3)
    return {3: spine, 6: spine, 9: spine,
            12: rot(0, -0.4 * b(lean)),
            15: rot(1, b(head_yaw)) @ rot(0, b(head_pitch) - 0.3 * b(lean)),
            16: rot(0, -b(arm_l)) @ rot(2, -b(down)), 17: rot(0, -b(arm_r)) @ rot(2, b(down)),
            18: rot(1, -b(elbow_l)), 19: rot(1, b(elbow_r))}


def _untwisted(xy, heading, z, lean) -> Pelvis:
    """A pelvis with no twist or roll: ``xy (T, 2)``, ``heading (T,)``, ``z``, ``lean``."""
    n = len(heading)
    return Pelvis(xy=xy, heading=heading, z=z, yaw=np.zeros(n), lean=lean, roll=np.zeros(n))


def standing_feet(sk: Skeleton, xy, phi, toe_out, width=1.0):
    """Flat-foot positions and headings ``[(xy, psi) left, right]`` under a body standing at
    ``xy`` facing ``phi``, feet ``width`` times the rest stance apart."""
    fwd, left = ground_dirs(phi)
    out = []
    for side in (0, 1):
        r = sk.legs[side].ankle_rest
        pos = xy + left * r[0] * width + fwd * r[2]
        out.append((pos, phi + (toe_out if side == 0 else -toe_out)))
    return out


# ---------------------------------------------------------------------------------------------
# Walking and running: a cyclic gait along a straight or gently curving path
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Gait:
    speed: float      # m/s
    cycle: float      # s, one stride (two steps)
    duty: float       # stance fraction of the cycle
    strike: Strike
    push: PushOff
    lift: float       # swing height, m
    width: float      # step width, times the rest stance
    omega: float      # turn rate of the path, rad/s
    phi0: float       # path heading at t = 0
    start: np.ndarray  # (2,) path position at t = 0
    phase0: float     # time of the first left heel strike
    toe_out: float
    sway: float       # lateral pelvis sway, m
    bob: float        # vertical pelvis bob, m
    lean: float
    arm_amp: float
    elbow: float
    yaw_amp: float    # pelvis twist
    delta: float      # feet this far ahead of the rest stance, m


def _gait_params(rng, seconds, run, slow) -> _Gait:
    """Draw a gait's parameters (in this order)."""
    if run:
        v, jitter, duty = rng.uniform(2.6, 3.6), rng.uniform(-1, 1), rng.uniform(0.36, 0.40)
        tc = (0.78 - 0.12 * (v - 2.6)) * (1 + 0.02 * jitter)
        strike = Strike(rng.uniform(0.025, 0.035), -np.radians(rng.uniform(8, 14)), True)
        push = PushOff(rng.uniform(0.07, 0.09), -np.radians(rng.uniform(28, 38)))
        lift, width = rng.uniform(0.15, 0.22), rng.uniform(0.6, 0.8)
    else:
        v, jitter, duty = rng.uniform(0.95, 1.45), rng.uniform(-1, 1), rng.uniform(0.60, 0.64)
        tc = (1.2 - 0.4 * (v - 0.95)) * (1 + 0.02 * jitter)
        strike = Strike(rng.uniform(0.06, 0.09), np.radians(rng.uniform(6, 10)), False)
        push = PushOff(rng.uniform(0.13, 0.18), -np.radians(rng.uniform(22, 32)))
        lift, width = rng.uniform(0.05, 0.09), rng.uniform(0.9, 1.15)
        if slow:  # backwards walking: shorter, slower strides
            v, tc = 0.65 * v, 1.1 * tc
    omega = rng.uniform(-0.15, 0.15) if rng.random() < 0.4 else 0.0
    if seconds > 60.0 and abs(omega) < 0.08:
        # Long (benchmark) sequences walk in circles of 10-20 m instead of kilometres away,
        # where float32 coordinates would lose millimetres.
        omega = 0.08 if omega >= 0 else -0.08
    phi0, start = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    # In step from the start: the first left heel strike 5-15 % of a cycle into the motion
    # (walking backwards: the last one, in forward time, that far before its end).
    lead = rng.uniform(0.05, 0.15) * tc
    phase0 = (seconds - lead) % tc if slow else lead
    toe_out = np.radians(rng.uniform(2, 8))
    sway, bob = rng.uniform(0.01, 0.025) * (0.5 if run else 1.0), rng.uniform(0.005, 0.015)
    lean = np.radians(rng.uniform(8, 13) if run else rng.uniform(1, 5))
    arm_amp = np.radians(rng.uniform(30, 40) if run else rng.uniform(12, 25))
    elbow = np.radians(rng.uniform(75, 95) if run else rng.uniform(10, 25))
    yaw_amp = np.radians(rng.uniform(3, 7))
    delta = rng.uniform(0.0, 0.04)
    return _Gait(speed=v, cycle=tc, duty=duty, strike=strike, push=push, lift=lift, width=width,
                 omega=omega, phi0=phi0, start=start, phase0=phase0, toe_out=toe_out, sway=sway,
                 bob=bob, lean=lean, arm_amp=arm_amp, elbow=elbow, yaw_amp=yaw_amp, delta=delta)


def _gait_path(g: _Gait, t):
    """Ground position ``(T, 2)`` and heading ``(T,)`` along the gait's path at times ``t``."""
    t = np.asarray(t, dtype=np.float64)
    phi = g.phi0 + g.omega * t
    if abs(g.omega) < 1e-9:
        xy = g.start + g.speed * t[..., None] * np.array([np.cos(g.phi0), np.sin(g.phi0)])
    else:
        xy = g.start + (g.speed / g.omega) * np.stack([np.sin(phi) - np.sin(g.phi0),
                                                       np.cos(g.phi0) - np.cos(phi)], -1)
    return xy, phi


def _gait_stances(sk, g: _Gait, side, seconds) -> list:
    """The stances of one foot, from 2 s before the motion to 2 s after it."""
    tc = g.cycle
    off = g.phase0 + side * tc / 2
    leg = sk.legs[side]
    stances = []
    first, last = int(np.floor((-2.0 - off) / tc)), int(np.ceil((seconds + 2.0 - off) / tc))
    for k in range(first, last + 1):
        t_on = off + k * tc
        t_off = t_on + g.duty * tc
        xy, phi = _gait_path(g, 0.5 * (t_on + t_off))
        fwd, left = ground_dirs(phi)
        pos = xy + left * leg.ankle_rest[0] * g.width + fwd * (leg.ankle_rest[2] + g.delta)
        psi = phi + (g.toe_out if side == 0 else -g.toe_out)
        stances.append(Stance(t_on, t_off, pos, psi, g.strike, g.push, g.lift))
    return stances


def _gait_plan(rng, sk, seconds, *, run: bool, slow: bool = False) -> Plan:
    """Walking or running along a straight or gently curving path (cyclic gait)."""
    g = _gait_params(rng, seconds, run, slow)
    tc = g.cycle
    feet = [_gait_stances(sk, g, side, seconds) for side in (0, 1)]
    t_strike = (g.phase0, g.phase0 + tc / 2)
    t_mid = g.phase0 + g.duty * tc / 2

    def pelvis(t, limit_at):
        xy, phi = _gait_path(g, t)
        _, left = ground_dirs(phi)
        xy = xy + left * (g.sway * np.cos(2 * np.pi * (t - t_mid) / tc))[:, None]
        if run:  # highest in flight, between the stances
            z = sk.stand_z - 0.04 - 0.04 * np.cos(4 * np.pi * (t - t_mid) / tc)
        else:
            z = sk.stand_z - 0.012 + g.bob * np.cos(4 * np.pi * (t - t_mid) / tc)
        yaw = -g.yaw_amp * np.cos(2 * np.pi * (t - t_strike[0]) / tc)
        return Pelvis(xy=xy, heading=phi, z=z, yaw=yaw, lean=np.full(len(t), g.lean),
                      roll=np.zeros(len(t)))

    def upper(t, pel):
        return upper_body(t, arm_l=g.arm_amp * np.cos(2 * np.pi * (t - t_strike[1]) / tc),
                          arm_r=g.arm_amp * np.cos(2 * np.pi * (t - t_strike[0]) / tc),
                          elbow_l=g.elbow, elbow_r=g.elbow, lean=0.5 * g.lean, yaw=-pel.yaw)

    n_steps = sum(1 for f in feet for st in f if 0.0 <= st.t_on <= seconds)
    return Plan(feet, pelvis, upper, info={"speed": g.speed, "omega": g.omega, "steps": n_steps})


def _walk_plan(rng, sk, seconds) -> Plan:
    return _gait_plan(rng, sk, seconds, run=False)


def _walk_backwards_plan(rng, sk, seconds) -> Plan:
    """Walking backwards is forward walking played in reverse: heel strikes become toe-first
    landings and push-offs become heel-first lifts."""
    plan = _gait_plan(rng, sk, seconds, run=False, slow=True)
    return replace(plan, time_map=lambda t: seconds - t)


def _run_plan(rng, sk, seconds) -> Plan:
    return _gait_plan(rng, sk, seconds, run=True)


# ---------------------------------------------------------------------------------------------
# Motions on the spot
# ---------------------------------------------------------------------------------------------

def _stand_plan(rng, sk, seconds) -> Plan:
    """Standing still: feet planted throughout; sway, breathing, maybe looking around."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    variant = ["still", "look", "shift"][int(rng.integers(3))]
    toe_out = np.radians(rng.uniform(3, 10))
    width = rng.uniform(0.9, 1.3)
    feet = [[Stance(-1.0, seconds + 1.0, p, psi)]
            for p, psi in standing_feet(sk, xy0, phi0, toe_out, width)]
    f_sway, a_sway = rng.uniform(0.15, 0.4), rng.uniform(0.005, 0.015)
    ph = rng.uniform(0, 2 * np.pi)
    t_shift = rng.uniform(0.3, 0.6) * seconds
    look = rng.uniform(0.5, 0.9) * rng.choice([-1, 1])
    arm_l, arm_r = rng.uniform(-0.1, 0.15, size=2)

    def pelvis(t, limit_at):
        _, left = ground_dirs(phi0)
        lat = a_sway * np.sin(2 * np.pi * f_sway * t + ph)
        if variant == "shift":
            lat = lat + keyframes(t, [t_shift - 0.5, t_shift + 0.3], [0.0, 0.05])
        xy = xy0 + left * lat[:, None]
        z = sk.stand_z - 0.01 + 0.003 * np.sin(2 * np.pi * 0.25 * t)
        n = len(t)
        return _untwisted(xy, np.full(n, phi0), z, lean=np.full(n, 0.02))

    def upper(t, pel):
        head = 0.0
        if variant == "look":
            q = seconds / 4
            head = keyframes(t, [q * 0.5, q * 1.5, q * 2.5, q * 3.5], [0.0, look, -look, 0.0])
        return upper_body(t, arm_l=arm_l, arm_r=arm_r, head_yaw=head)

    return Plan(feet, pelvis, upper,
                info={"variant": variant, "look_first": "left" if look > 0 else "right"})


def _turn_plan(rng, sk, seconds) -> Plan:
    """Turning on the spot by 90-180 degrees with small flat-footed steps."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    angle = np.radians(rng.uniform(90, 180)) * rng.choice([-1, 1])
    n_steps = int(np.ceil(abs(angle) / np.radians(50))) + 1
    t0 = rng.uniform(0.3, 0.7)
    step = min(rng.uniform(0.38, 0.5), max(0.25, (seconds - t0 - 0.4) / n_steps))
    swing = 0.8 * step
    toe_out, lift = np.radians(rng.uniform(3, 8)), rng.uniform(0.03, 0.06)
    t_end = t0 + (n_steps - 1) * step + swing  # the last foot lands facing the new way
    heading = lambda t: keyframes(t, [t0, t_end], [phi0, phi0 + angle])  # noqa: E731
    first = 0 if angle > 0 else 1  # lead with the foot on the turning side
    init = standing_feet(sk, xy0, phi0, toe_out)
    # Each foot alternates stance (planted) and swing (lifted), leading foot first.
    feet = [[], []]
    state = [(-1.0,) + init[0], (-1.0,) + init[1]]
    for i in range(n_steps):
        side = first if i % 2 == 0 else 1 - first
        t_lift, t_land = t0 + i * step, t0 + i * step + swing
        on, pos, psi = state[side]
        feet[side].append(Stance(on, t_lift, pos, psi, lift=lift))
        facing_then = float(heading(np.array([t_land]))[0])
        pos_new, psi_new = standing_feet(sk, xy0, facing_then, toe_out)[side]
        state[side] = (t_land, pos_new, psi_new)
    for side in (0, 1):
        on, pos, psi = state[side]
        feet[side].append(Stance(on, seconds + 1.0, pos, psi, lift=lift))

    def pelvis(t, limit_at):
        n = len(t)
        return _untwisted(np.broadcast_to(xy0, (n, 2)).copy(), heading(t),
                          z=np.full(n, sk.stand_z - 0.02), lean=np.full(n, 0.03))

    def upper(t, pel):
        return upper_body(t, arm_l=0.05, arm_r=0.05, head_yaw=0.25 * np.sign(angle) *
                          np.sin(np.pi * np.clip((t - t0) / (t_end - t0), 0, 1)))

    return Plan(feet, pelvis, upper, info={"angle": float(np.degrees(angle)), "steps": n_steps})


def _jump_plan(rng, sk, seconds) -> Plan:
    """A two-footed jump, in place or forward: crouch, push off, flight, land, recover."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    dist = rng.uniform(0.3, 0.7) if rng.random() < 0.6 else rng.uniform(0.0, 0.1)
    toe_out = np.radians(rng.uniform(3, 8))
    t_c0 = rng.uniform(0.3, 0.6) * min(1.0, seconds / 3.0)
    t_c1 = t_c0 + rng.uniform(0.3, 0.45)            # crouched: push-off starts
    push = rng.uniform(0.12, 0.16)
    t_to = t_c1 + push                                # take-off
    flight = rng.uniform(0.3, 0.42)
    t_land = t_to + flight
    crouch, absorb = rng.uniform(0.1, 0.2), rng.uniform(0.06, 0.14)
    strike = Strike(0.05, -np.radians(rng.uniform(12, 20)), True)  # land on the toes first
    fwd, _ = ground_dirs(phi0)
    before = standing_feet(sk, xy0, phi0, toe_out)
    after = standing_feet(sk, xy0 + fwd * dist, phi0, toe_out)
    feet = []
    for side in (0, 1):
        feet.append([
            Stance(-1.0, t_to, before[side][0], before[side][1],
                   push=PushOff(push, -np.radians(rng.uniform(28, 36))),
                   lift=rng.uniform(0.06, 0.12)),
            Stance(t_land, seconds + 1.0, after[side][0], after[side][1], strike=strike),
        ])
    z0 = sk.stand_z - 0.015
    key_t = [t_c0, t_c1, t_to, t_land, t_land + 0.3, t_land + 0.8]

    def pelvis(t, limit_at):
        n = len(t)
        xy = xy0 + fwd * keyframes(t, [t_c1 - 0.1, t_land + 0.15], [0.0, dist])[:, None]
        z_to, z_land = limit_at(np.array([t_to - 1e-4, t_land + 1e-4]))
        z = keyframes(t, key_t, [z0, z0 - crouch, z0 + 0.15, z_land, z0 - absorb, z0])
        # Ballistic flight through the take-off and landing heights.
        v0 = (z_land - z_to) / flight + 0.5 * 9.81 * flight
        tau = t - t_to
        z = np.where((tau > 0) & (t < t_land), z_to + v0 * tau - 0.5 * 9.81 * tau * tau, z)
        lean = keyframes(t, key_t, [0.03, 0.35, 0.1, 0.1, 0.3, 0.03])
        return _untwisted(xy, np.full(n, phi0), z, lean)

    def upper(t, pel):
        swing = keyframes(t, [t_c0, t_c1, t_to, t_land, t_land + 0.5], [0.0, -0.7, 1.2, 0.4, 0.0])
        return upper_body(t, arm_l=swing, arm_r=swing, elbow_l=0.3, elbow_r=0.3,
                          lean=0.5 * pel.lean)

    return Plan(feet, pelvis, upper, info={"distance": dist}, follow_limit=False)


def _kick_plan(rng, sk, seconds) -> Plan:
    """A forward kick with one leg while the other foot stays planted."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    side = int(rng.integers(2))
    toe_out = np.radians(rng.uniform(3, 8))
    dur = rng.uniform(0.7, 0.95)
    t_k0 = rng.uniform(0.35, 0.6) * max(0.5, seconds - dur)
    t_k1 = t_k0 + dur
    height = np.radians(rng.uniform(45, 80))   # leg elevation at the top of the kick
    stand = standing_feet(sk, xy0, phi0, toe_out)
    feet = [None, None]
    pos, psi = stand[side]
    feet[side] = [Stance(-1.0, t_k0, pos, psi, push=PushOff(0.1, -np.radians(20)), lift=0.1,
                         kick=True),
                  Stance(t_k1, seconds + 1.0, pos, psi)]
    feet[1 - side] = [Stance(-1.0, seconds + 1.0, *stand[1 - side])]
    _, left = ground_dirs(phi0)
    shift = (1.0 if side == 1 else -1.0) * rng.uniform(0.03, 0.05)  # weight onto the support foot

    def raised(t):  # 0 -> 1 -> 0 over the kick
        return keyframes(t, [t_k0, t_k0 + 0.55 * dur, t_k1], [0.0, 1.0, 0.0])

    def pelvis(t, limit_at):
        n = len(t)
        w = keyframes(t, [t_k0 - 0.3, t_k0, t_k1, t_k1 + 0.3], [0.0, 1.0, 1.0, 0.0])
        xy = xy0 + left * (shift * w)[:, None]
        return _untwisted(xy, np.full(n, phi0), z=sk.stand_z - 0.015 - 0.03 * w,
                          lean=0.03 - 0.15 * raised(t))

    def upper(t, pel):
        up = raised(t)
        # The arm opposite the kicking leg swings forward, the other one back.
        arm_l, arm_r = (0.6 * up, -0.3 * up) if side == 1 else (-0.3 * up, 0.6 * up)
        return upper_body(t, down=np.radians(60), lean=-0.5 * 0.15 * up, arm_l=arm_l,
                          arm_r=arm_r)

    return Plan(feet, pelvis, upper, kick=Kick(side, height),
                info={"side": "left" if side == 0 else "right"})


def _crouch_plan(rng, sk, seconds) -> Plan:
    """Squatting / sitting down on the heels and standing up again, feet planted."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    variant = "sit" if rng.random() < 0.4 else "squat"
    depth = rng.uniform(0.35, 0.45) if variant == "sit" else rng.uniform(0.22, 0.38)
    back = rng.uniform(0.08, 0.15) if variant == "sit" else rng.uniform(0.03, 0.08)
    toe_out = np.radians(rng.uniform(5, 15))
    width = rng.uniform(1.1, 1.6)
    feet = [[Stance(-1.0, seconds + 1.0, p, psi)]
            for p, psi in standing_feet(sk, xy0, phi0, toe_out, width)]
    reps = 2 if seconds > 5.5 and rng.random() < 0.5 else 1
    slot = seconds / reps
    keys_t, keys_v = [], []
    for r in range(reps):
        a = r * slot + rng.uniform(0.1, 0.2) * slot
        down = a + rng.uniform(0.2, 0.3) * slot
        up = down + rng.uniform(0.15, 0.3) * slot
        top = min(up + rng.uniform(0.2, 0.3) * slot, (r + 1) * slot)
        keys_t += [a, down, up, top]
        keys_v += [0.0, 1.0, 1.0, 0.0]
    fwd, _ = ground_dirs(phi0)
    z0 = sk.stand_z - 0.012

    def pelvis(t, limit_at):
        n = len(t)
        d = keyframes(t, keys_t, keys_v)
        return _untwisted(xy0 - fwd * (back * d)[:, None], np.full(n, phi0),
                          z=z0 - depth * d, lean=0.03 + 0.45 * d)

    def upper(t, pel):
        d = keyframes(t, keys_t, keys_v)
        return upper_body(t, arm_l=1.2 * d, arm_r=1.2 * d, elbow_l=0.2 + 0.3 * d,
                          elbow_r=0.2 + 0.3 * d, lean=0.2 * d, head_pitch=-0.3 * d)

    return Plan(feet, pelvis, upper, info={"variant": variant, "reps": reps})


_PLANNERS = {"walk": _walk_plan, "walk_backwards": _walk_backwards_plan, "run": _run_plan,
             "jump": _jump_plan, "stand": _stand_plan, "turn": _turn_plan, "kick": _kick_plan,
             "crouch": _crouch_plan}
KINDS = tuple(_PLANNERS)  # the order matters: the universe's kinds are a permutation of it


def make_plan(kind: str, rng, sk: Skeleton, seconds: float) -> Plan:
    """The :class:`Plan` of a motion of ``kind`` lasting ``seconds``, drawn from ``rng``."""
    if kind not in _PLANNERS:
        raise ValueError(f"unknown motion kind {kind!r}; expected one of {KINDS}")
    return _PLANNERS[kind](rng, sk, seconds)
