"""Grounding: the objects a command names, mapped onto objects the simulated scene can hold.

Commands are open-vocabulary (``put can onto black tray``, ``pick marker up``); the robot
world holds the catalogue of ``vocabulary.CATEGORIES`` in the colours of
``vocabulary.COLOURS``. :func:`ground_command` maps each phrase by this rule:

1. **Colour**: the phrase's first colour word (``black tray`` -> black). A phrase without one
   gets the category's first catalogue colour; when the command's two objects would then be
   the same (colour, category), the second takes the category's next colour (or the next of
   ``COLOURS``), so the scene can tell them apart.
2. **Category**: the phrase's last word when it is a catalogue category (``wooden block`` ->
   block: *exact category*). Otherwise the category of the same primitive shape listed for
   that word in ``SHAPE_CLASSES`` (``marker`` -> spoon, a capsule: *nearest shape class*).
   A word in neither cannot be grounded (``frog``).
3. **Role**: the object a primitive acts on must be a pickable category (the suction gripper
   lifts it); the place of ``put`` must be a placeable one (a bowl, plate, tray, pot or basket
   it can be lowered into or onto); the place of ``move`` may be any category.

A phrase that breaks a rule raises :class:`GroundingError` with the reason, which
``execution.execute_command`` reports as the outcome ``cannot_ground``.
"""

from __future__ import annotations

from dataclasses import dataclass

from h2r_pipeline import vocabulary

#: Everyday nouns outside the catalogue -> the catalogue category of the nearest primitive
#: shape (box, cylinder, sphere, capsule, ellipsoid, cup, bowl, plate, tray).
SHAPE_CLASSES: dict[str, str] = {
    # boxes
    "cube": "block", "brick": "block", "dice": "block", "die": "block",
    "book": "box", "carton": "box", "package": "box", "case": "box",
    # cylinders
    "tin": "can", "jar": "can", "tube": "can", "glass": "cup", "mug": "cup",
    "flask": "bottle", "canister": "bottle",
    # capsules (long and thin)
    "marker": "spoon", "pen": "spoon", "pencil": "spoon", "stick": "spoon", "fork": "spoon",
    "knife": "spoon", "brush": "spoon", "cucumber": "carrot",
    # spheres and ellipsoids
    "orange": "apple", "tomato": "apple", "peach": "apple", "plum": "apple",
    "potato": "egg", "kiwi": "lemon",
    # placeables
    "dish": "plate", "saucer": "plate", "lid": "plate", "container": "bowl", "basin": "bowl",
    "bin": "basket", "crate": "basket", "board": "tray", "pan": "pot",
}


class GroundingError(ValueError):
    """A phrase that maps onto nothing the simulated scene can hold, and why."""


@dataclass(frozen=True)
class GroundedObject:
    """A phrase's catalogue object and how it was found (``exact category`` or
    ``nearest shape class``; ``default colour`` when the phrase named none)."""

    phrase: str
    colour: str
    category: str
    how: str

    @property
    def catalogue_phrase(self) -> str:
        return vocabulary.object_phrase(self.colour, self.category)


def ground_category(phrase: str) -> tuple[str, str]:
    """(category, how) of a phrase by rule 2, or GroundingError."""
    _, rest = vocabulary.split_phrase(phrase)
    head = rest.split()[-1] if rest else ""
    if head in vocabulary.CATEGORIES:
        return head, "exact category"
    if head in SHAPE_CLASSES:
        return SHAPE_CLASSES[head], "nearest shape class"
    raise GroundingError(f"{phrase!r}: {head!r} is no catalogue category and has no shape class "
                         "(see robot_imitation.grounding.SHAPE_CLASSES)")


def _colours_for(category: str) -> list[str]:
    own = list(vocabulary.CATEGORIES[category].colours)
    return own + [c for c in vocabulary.COLOURS if c not in own]


def ground_phrase(phrase: str, role: str | None, avoid: tuple[str, str] | None = None
                  ) -> GroundedObject:
    """Ground one phrase (rules 1-3); ``role`` is the role its category must have (None: any),
    ``avoid`` a (colour, category) already taken by the command's other object."""
    category, how = ground_category(phrase)
    cat = vocabulary.CATEGORIES[category]
    if role is not None and cat.role != role:
        raise GroundingError(f"{phrase!r} grounds to {category!r}, a {cat.role} category, but "
                             f"the command needs a {role} one here")
    colour, _ = vocabulary.split_phrase(phrase)
    if colour is None:
        options = [c for c in _colours_for(category) if (c, category) != avoid]
        colour, how = options[0], f"{how}, default colour"
    elif (colour, category) == avoid:
        raise GroundingError(f"{phrase!r} names the same object as the command's other phrase")
    return GroundedObject(phrase, colour, category, how)


@dataclass(frozen=True)
class GroundedCommand:
    """A parsed command with its objects grounded; ``command`` is the catalogue form the
    simulated scene is built from (``put red can onto black tray``)."""

    parsed: vocabulary.ParsedCommand
    object: GroundedObject
    target: GroundedObject | None
    command: str


def ground_command(parsed: vocabulary.ParsedCommand) -> GroundedCommand:
    """Ground a robot-primitive command's object and place (module rule) or GroundingError."""
    obj = ground_phrase(parsed.object, "pickable")
    target = None
    if parsed.target is not None:
        role = "placeable" if parsed.primitive == "put" else None
        target = ground_phrase(parsed.target, role, avoid=(obj.colour, obj.category))
    text = vocabulary.render_command(parsed.action, obj.catalogue_phrase,
                                     target.catalogue_phrase if target else None)
    return GroundedCommand(parsed, obj, target, text)
