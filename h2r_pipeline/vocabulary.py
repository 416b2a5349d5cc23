"""The shared vocabulary of both stages: object catalogue, action classes and command grammar.

One module so that a command such as ``put red block into yellow bowl`` names objects and
actions that exist in the synthetic demonstrations, in the captioner and in the robot world.

Object sets follow the paper's protocol (Sec. 4.1): a *standard* set of 12 categories seen in
training and a *novel* set of 9 categories used only for zero-shot testing. The categories are
ones we can build from simple shapes in PyBullet, since the paper's household meshes are not
available offline.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

Role = Literal["pickable", "placeable"]
ObjectSet = Literal["standard", "novel"]
Primitive = Literal["reach", "pick", "move", "put", "none"]

#: The robot primitives of the paper (Sec. 3.3), in a fixed order used for partitions.
PRIMITIVES: tuple[str, ...] = ("reach", "pick", "move", "put")

#: Colour words and their RGB in [0, 1]. Ten colours, as in the authors' scenes.
COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.10, 0.10),
    "green": (0.10, 0.65, 0.15),
    "blue": (0.10, 0.25, 0.85),
    "yellow": (0.95, 0.85, 0.10),
    "orange": (0.98, 0.50, 0.05),
    "purple": (0.50, 0.15, 0.65),
    "pink": (0.98, 0.55, 0.75),
    "brown": (0.45, 0.28, 0.12),
    "white": (0.95, 0.95, 0.95),
    "black": (0.08, 0.08, 0.08),
}


@dataclass(frozen=True)
class Category:
    """An object category: its name, role, which set it belongs to, and a primitive shape.

    ``shape`` is one of: box, sphere, cylinder, capsule, ellipsoid, bowl, plate, tray, cup, ring.
    ``size`` is (x, y, z) extent in metres; the builders in ``synthetic`` and ``robot_imitation``
    turn (shape, size) into PyBullet bodies.
    """

    name: str
    role: Role
    object_set: ObjectSet
    shape: str
    size: tuple[float, float, float]
    #: colours this category may take (all colours unless a category is naturally coloured)
    colours: tuple[str, ...] = tuple(COLOURS)


_ALL = tuple(COLOURS)
CATEGORIES: dict[str, Category] = {
    c.name: c
    for c in [
        # standard set: 12 categories (9 pickable, 3 placeable)
        Category("block", "pickable", "standard", "box", (0.04, 0.04, 0.04)),
        Category("cylinder", "pickable", "standard", "cylinder", (0.04, 0.04, 0.05)),
        Category("ball", "pickable", "standard", "sphere", (0.045, 0.045, 0.045)),
        Category("cup", "pickable", "standard", "cup", (0.05, 0.05, 0.06)),
        Category("bottle", "pickable", "standard", "cylinder", (0.035, 0.035, 0.09)),
        Category("apple", "pickable", "standard", "sphere", (0.055, 0.055, 0.055),
                 ("red", "green", "yellow")),
        Category("egg", "pickable", "standard", "ellipsoid", (0.035, 0.035, 0.05),
                 ("white", "brown")),
        Category("box", "pickable", "standard", "box", (0.06, 0.04, 0.03)),
        Category("spoon", "pickable", "standard", "capsule", (0.10, 0.02, 0.015)),
        Category("bowl", "placeable", "standard", "bowl", (0.12, 0.12, 0.05)),
        Category("plate", "placeable", "standard", "plate", (0.14, 0.14, 0.015)),
        Category("tray", "placeable", "standard", "tray", (0.16, 0.12, 0.03)),
        # novel set: 9 categories never used for training (7 pickable, 2 placeable)
        Category("carrot", "pickable", "novel", "capsule", (0.10, 0.025, 0.025), ("orange",)),
        Category("banana", "pickable", "novel", "capsule", (0.11, 0.03, 0.03), ("yellow",)),
        Category("lemon", "pickable", "novel", "ellipsoid", (0.05, 0.04, 0.04),
                 ("yellow", "green")),
        Category("strawberry", "pickable", "novel", "ellipsoid", (0.035, 0.035, 0.04), ("red",)),
        Category("grape", "pickable", "novel", "sphere", (0.025, 0.025, 0.025),
                 ("green", "purple")),
        Category("can", "pickable", "novel", "cylinder", (0.045, 0.045, 0.07)),
        Category("ring", "pickable", "novel", "ring", (0.05, 0.05, 0.015)),
        Category("pot", "placeable", "novel", "cup", (0.13, 0.13, 0.07)),
        Category("basket", "placeable", "novel", "tray", (0.15, 0.15, 0.06)),
    ]
}


def categories(object_set: ObjectSet | None = None, role: Role | None = None) -> list[Category]:
    """Categories filtered by set and role, in catalogue order."""
    return [
        c
        for c in CATEGORIES.values()
        if (object_set is None or c.object_set == object_set) and (role is None or c.role == role)
    ]


@dataclass(frozen=True)
class ActionClass:
    """One action class of the Action Understanding Module.

    ``primitive`` is the robot primitive the class maps to ("none" for look-alike distractors
    that the robot should not imitate). ``template`` is the grammar-free command with
    ``{object}`` and optionally ``{target}``; ``needs_target`` says whether it has a target.
    """

    name: str
    primitive: Primitive
    template: str
    description: str

    @property
    def needs_target(self) -> bool:
        return "{target}" in self.template


#: Ten action classes (the paper distinguishes ten fundamental actions, Sec. 3.1): the four
#: robot primitives plus look-alike distractors so that recognition needs temporal reasoning.
ACTIONS: dict[str, ActionClass] = {
    a.name: a
    for a in [
        ActionClass("reach", "reach", "reach {object}", "touching something"),
        ActionClass("pick", "pick", "pick {object} up", "picking something up"),
        ActionClass("move", "move", "move {object} to {target}",
                    "moving something next to something"),
        ActionClass("put_into", "put", "put {object} into {target}",
                    "putting something into something"),
        ActionClass("put_onto", "put", "put {object} onto {target}",
                    "putting something onto something"),
        ActionClass("push_left", "none", "push {object} left",
                    "pushing something from right to left"),
        ActionClass("push_right", "none", "push {object} right",
                    "pushing something from left to right"),
        ActionClass("lift_put_back", "none", "lift {object} and put it back",
                    "lifting something up and putting it back"),
        ActionClass("pretend_pick", "none", "pretend to pick {object} up",
                    "pretending to pick something up"),
        ActionClass("take_out", "none", "take {object} out of {target}",
                    "taking something out of something"),
    ]
}

ACTION_NAMES: tuple[str, ...] = tuple(ACTIONS)
MAX_COMMAND_WORDS = 8
NONE_COMMAND = "none"


def object_phrase(colour: str, category: str) -> str:
    """The object phrase used in commands, e.g. ``red block``."""
    return f"{colour} {category}"


def render_command(action: str, obj: str, target: str | None = None,
                   max_words: int | None = MAX_COMMAND_WORDS) -> str:
    """Render the grammar-free command of Eq. (3), S = A + I, e.g. ``put red block into yellow bowl``.

    Raises ValueError when the action is unknown, a target is missing or superfluous, or the
    command would exceed ``max_words`` (the paper's 8-word limit; None: no limit, for ground
    truth written with longer free phrases).
    """
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}")
    a = ACTIONS[action]
    if a.needs_target and not target:
        raise ValueError(f"action {action!r} needs a target (template {a.template!r})")
    if not a.needs_target and target:
        raise ValueError(f"action {action!r} takes no target, got {target!r}")
    text = a.template.format(object=obj, target=target or "")
    if max_words is not None and len(text.split()) > max_words:
        raise ValueError(f"command {text!r} has more than {max_words} words")
    return text


@dataclass(frozen=True)
class ParsedCommand:
    """A command split back into its parts; phrases are free noun phrases (``can``,
    ``black tray``, ``red block``)."""

    action: str
    primitive: Primitive
    object: str
    target: str | None


class CommandError(ValueError):
    """A command that cannot be read; ``kind`` is ``unknown_action_word`` (the first word(s)
    start no template), ``grammar`` (a known action word in a form no template has) or
    ``bad_phrase`` (an object phrase that is not 1-3 plain words)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


#: Object phrases are free noun phrases of one to three words, colour optional.
MAX_PHRASE_WORDS = 3
_WORD = re.compile(r"^[a-z0-9][a-z0-9'-]*$")
#: the templates' own small words; a phrase may not contain them, so a command splits one way
RESERVED_WORDS = frozenset(
    w for a in ACTIONS.values()
    for w in a.template.replace("{object}", " ").replace("{target}", " ").split()
    if w not in {"left", "right"}
)


def phrase_problem(phrase: str) -> str | None:
    """Why ``phrase`` is not an object phrase (1-3 words of a-z 0-9 ' -, none of the templates'
    own words such as ``into``), or None when it is one."""
    words = phrase.split()
    if not words:
        return "an empty object phrase"
    if len(words) > MAX_PHRASE_WORDS:
        return (f"object phrase {phrase!r} has {len(words)} words; at most {MAX_PHRASE_WORDS} "
                "(e.g. 'black tray', 'wooden block')")
    bad = [w for w in words if not _WORD.match(w)]
    if bad:
        return f"object phrase {phrase!r} has characters outside a-z 0-9 ' - ({bad[0]!r})"
    reserved = [w for w in words if w in RESERVED_WORDS]
    if reserved:
        return f"object phrase {phrase!r} contains the template word {reserved[0]!r}"
    return None


def split_phrase(phrase: str) -> tuple[str | None, str]:
    """``'red block'`` -> ``('red', 'block')``, ``'wooden block'`` -> ``(None, 'wooden block')``:
    the first colour word of the vocabulary (if any) and the remaining words."""
    words = phrase.lower().split()
    for i, w in enumerate(words):
        if w in COLOURS and len(words) > 1:
            return w, " ".join(words[:i] + words[i + 1:])
    return None, " ".join(words)


def _template_regex(template: str) -> re.Pattern[str]:
    phrase = r"(.+?)"
    pattern = re.escape(template).replace(r"\{object\}", phrase).replace(r"\{target\}", phrase)
    return re.compile(f"^{pattern}$")


_TEMPLATE_RES = [(a, _template_regex(a.template)) for a in ACTIONS.values()]
#: the first word of each action's template (``pretend``, ``take``, ...) and its templates
ACTION_WORDS: dict[str, list[str]] = {}
for _a in ACTIONS.values():
    ACTION_WORDS.setdefault(_a.template.split()[0], []).append(_a.template)


def parse_command(text: str) -> ParsedCommand:
    """Parse a grammar-free command into action and its free object/target phrases.

    ``put can onto tray``, ``reach frog`` and ``put wooden block into black bowl`` parse; the
    phrases are not checked against the object catalogue (``robot_imitation.grounding`` maps
    them onto the simulated scene). Raises :class:`CommandError` (a ValueError) naming the
    command: an unknown first word, a known action word in no template's form, or a bad phrase.
    """
    norm = " ".join(text.lower().split())
    if not norm:
        raise CommandError("grammar", "empty command")
    first = norm.split()[0]
    if first not in ACTION_WORDS:
        raise CommandError("unknown_action_word", (
            f"command {text!r}: unknown action word {first!r}; a command starts with one of "
            f"{', '.join(ACTION_WORDS)}"))
    for action, rx in _TEMPLATE_RES:
        m = rx.match(norm)
        if not m:
            continue
        phrases = [g.strip() for g in m.groups()]
        problems = [why for why in map(phrase_problem, phrases) if why]
        if problems:
            continue  # another template may split the words another way
        obj = phrases[0]
        target = phrases[1] if len(phrases) > 1 else None
        return ParsedCommand(action.name, action.primitive, obj, target)
    forms = " | ".join(t.replace("{object}", "X").replace("{target}", "Y")
                       for t in ACTION_WORDS[first])
    for _action, rx in _TEMPLATE_RES:  # the form matched but a phrase did not: say which
        m = rx.match(norm)
        if m:
            why = next(w for w in map(phrase_problem, (g.strip() for g in m.groups())) if w)
            raise CommandError("bad_phrase", f"command {text!r}: {why}")
    raise CommandError("grammar", (
        f"command {text!r} does not fit the grammar of {first!r}: expected {forms} "
        "(X, Y: object phrases of 1-3 words)"))
