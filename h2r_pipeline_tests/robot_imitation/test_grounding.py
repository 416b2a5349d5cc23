"""Grounding: free object phrases onto the simulated scene's catalogue, by the documented rule."""

import pytest

from h2r_pipeline import vocabulary
from h2r_pipeline.robot_imitation.grounding import (
    SHAPE_CLASSES,
    GroundingError,
    ground_command,
    ground_phrase,
)


@pytest.mark.parametrize(("phrase", "expected", "how"), [
    ("red block", ("red", "block"), "exact category"),
    ("wooden block", ("red", "block"), "exact category, default colour"),
    ("black tray", ("black", "tray"), "exact category"),
    ("can", ("red", "can"), "exact category, default colour"),
    ("banana", ("yellow", "banana"), "exact category, default colour"),
    ("blue marker", ("blue", "spoon"), "nearest shape class"),
    ("coffee mug", ("red", "cup"), "nearest shape class, default colour"),
])
def test_phrase_grounds_by_category_then_shape_class(phrase, expected, how):
    g = ground_phrase(phrase, None)
    assert (g.colour, g.category) == expected and g.how == how


def test_unknown_word_and_wrong_role_cannot_be_grounded_with_the_reason():
    with pytest.raises(GroundingError, match="'frog' is no catalogue category and has no shape"):
        ground_phrase("green frog", None)
    with pytest.raises(GroundingError, match="a placeable category, but the command needs a "
                                             "pickable one"):
        ground_command(vocabulary.parse_command("pick tray up"))


def test_two_uncoloured_objects_of_one_category_get_different_colours():
    g = ground_command(vocabulary.parse_command("move wooden block to block"))
    assert g.command == "move red block to green block"
    with pytest.raises(GroundingError, match="same object"):
        ground_command(vocabulary.parse_command("move red block to red block"))


def test_put_needs_a_placeable_place_and_move_takes_any():
    assert ground_command(vocabulary.parse_command("put can onto dish")).command == \
        "put red can onto red plate"
    with pytest.raises(GroundingError, match="needs a placeable one"):
        ground_command(vocabulary.parse_command("put wooden block onto wooden block"))
    assert ground_command(vocabulary.parse_command("move can to bottle")).command == \
        "move red can to red bottle"


def test_every_shape_class_names_a_catalogue_category_of_another_word():
    assert set(SHAPE_CLASSES.values()) <= set(vocabulary.CATEGORIES)
    assert not set(SHAPE_CLASSES) & set(vocabulary.CATEGORIES)
