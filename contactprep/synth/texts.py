"""English descriptions of synthetic motions: 1-3 per motion, from several templates per kind,
filled with the plan's facts (pace, curve direction, step count, turn direction and angle,
kicking leg)."""
from __future__ import annotations

# Template groups: a kind's own group, or one chosen by its facts (``_facts``). Fields: {s} /
# {S} the subject (lower / capitalised), {poss} / {obj} its pronouns, and the facts.
_TEMPLATES = {
    "walk": ["{S} walks forward.", "{s} walks {pace} {curve}.", "{S} takes {steps} steps forward.",
             "{S} is walking forward {pace}.", "walking forward.", "{s} walks ahead {curve}.",
             "{S} strolls forward."],
    "walk_backwards": ["{S} walks backwards.", "{s} takes {steps} steps backwards.",
                       "{S} is walking backward slowly.", "{s} walks in reverse.",
                       "Walking backwards carefully.", "{S} steps backwards {curve}."],
    "run": ["{S} runs forward.", "{s} is jogging {curve}.", "{S} jogs forward {pace}.",
            "{s} runs {curve}.", "Running forward.", "{S} runs ahead {pace}."],
    "run_fast": ["{S} sprints forward."],
    "jump_forward": ["{S} jumps forward.", "{s} does a standing long jump.",
                     "{S} jumps forward with both feet.",
                     "{s} bends {poss} knees and jumps forward.",
                     "A jump forward with both legs."],
    "jump_up": ["{S} jumps in place.", "{s} jumps up.", "{S} jumps straight up with both feet.",
                "{s} crouches and jumps up on the spot.", "jumping in place once."],
    "stand_still": ["{S} stands still.", "{s} is standing in place.", "{S} stands without moving.",
                    "standing still.", "{S} waits, standing."],
    "stand_look": ["{S} stands and looks around.",
                   "{s} looks to the {first} and then to the {other}.",
                   "{S} stands still, turning {poss} head.", "Standing, {s} looks around."],
    "stand_shift": ["{S} stands and shifts {poss} weight.",
                    "{s} stands still and shifts weight to one side.",
                    "{S} is standing and leans a little to the side.",
                    "standing while shifting weight."],
    "turn": ["{S} turns {side}.", "{s} turns to the {side} on the spot.",
             "{S} rotates in place to the {side}.", "{s} turns {amount} to the {side}.",
             "{S} steps around, turning {side}."],
    "turn_around": ["{S} turns around."],
    "kick": ["{S} kicks with the {side} foot.", "{s} kicks forward with {poss} {side} leg.",
             "{S} does a {side}-footed kick.", "{s} kicks something in front of {obj}.",
             "A forward kick with the {side} leg."],
    "crouch_squat": ["{S} squats down and stands back up.", "{s} crouches down and gets up again.",
                     "{S} bends {poss} knees into a squat.", "{s} does {squats}."],
    "crouch_sit": ["{S} sits down as if on a chair and stands up{twice}.",
                   "{s} lowers into a sitting position and rises again.",
                   "{S} crouches down low and stands back up.",
                   "sitting down on an invisible chair and getting up."],
}
_SUBJECTS = {"male": ("a man", "a person", "someone", "the man", "a human"),
             "female": ("a woman", "a person", "someone", "the woman", "a human"),
             "neutral": ("a person", "someone", "a human", "the person", "a figure")}
_PRONOUNS = {"male": ("his", "him"), "female": ("her", "her"), "neutral": ("their", "them")}


def _facts(kind, info):
    """Template groups and fields of a motion of ``kind`` with plan facts ``info``."""
    groups, f = [kind], {}
    if kind in ("walk", "walk_backwards", "run"):
        v, om = info["speed"], info["omega"]
        if kind == "run":
            f["pace"] = "fast" if v > 3.3 else "at a steady pace"
            groups += ["run_fast"] if v > 3.3 else []
        else:
            f["pace"] = "slowly" if v < 1.1 else "briskly" if v > 1.35 else "at a normal pace"
        f["curve"] = ("curving to the " + ("left" if om > 0 else "right")) if abs(om) > 0.05 \
            else "in a straight line"
        f["steps"] = info["steps"]
    elif kind == "jump":
        groups = ["jump_forward" if info["distance"] > 0.2 else "jump_up"]
    elif kind == "stand":
        groups = ["stand_" + info["variant"]]
        f["first"] = info.get("look_first", "left")
        f["other"] = "right" if f["first"] == "left" else "left"
    elif kind == "turn":
        a = abs(info["angle"])
        f["side"] = "left" if info["angle"] > 0 else "right"
        f["amount"] = "around" if a > 150 else f"about {int(round(a / 45.0)) * 45} degrees"
        groups += ["turn_around"] if a > 150 else []
    elif kind == "kick":
        f["side"] = info["side"]
    elif kind == "crouch":
        groups = ["crouch_" + info["variant"]]
        f["twice"] = " twice" if info["reps"] > 1 else ""
        f["squats"] = "two squats" if info["reps"] > 1 else "a squat"
    return groups, f


def describe(kind, info, gender, rng, n) -> list:
    """``n`` distinct English descriptions of a motion (fewer if its templates run out),
    templates filled from its plan's facts ``info``; draws from ``rng``."""
    subject = _SUBJECTS[gender][int(rng.integers(len(_SUBJECTS[gender])))]
    f = {"s": subject, "S": subject[0].upper() + subject[1:], "poss": _PRONOUNS[gender][0],
         "obj": _PRONOUNS[gender][1]}
    groups, facts = _facts(kind, info)
    f.update(facts)
    if groups[0] not in _TEMPLATES:
        raise ValueError(f"unknown motion kind {kind!r}")
    pool = [t for g in groups for t in _TEMPLATES[g]]
    pick = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    return [pool[i].format(**f) for i in pick]
