"""jamrl.spaces: which observations are pixels, which can be jammed at all."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from jamrl.errors import JamrlError
from jamrl.spaces import check_jammable, is_pixel_image


@pytest.mark.parametrize(
    ("space", "shown"),
    [
        (gym.spaces.Discrete(16), "Discrete(16) (a category)"),
        (gym.spaces.MultiBinary(5), "MultiBinary(5) (bits)"),
        (gym.spaces.MultiDiscrete([3, 4]), "MultiDiscrete([3 4]) (categories)"),
        (gym.spaces.Text(5), "Text (text)"),
        (gym.spaces.Tuple([gym.spaces.Discrete(2)] * 2), "(a Tuple space)"),
    ],
)
def test_an_observation_that_is_not_a_box_is_refused_saying_what_to_do(space, shown) -> None:
    with pytest.raises(JamrlError) as info:
        check_jammable(space)
    message = str(info.value)
    assert message.startswith("the environment observes ") and shown in message
    assert (
        "jamrl jams Box observations only" in message and "run it clean (timing never)" in message
    )
    assert ("FlattenObservation" in message) == (not isinstance(space, gym.spaces.Text))


def test_a_box_can_be_jammed_and_pixels_are_uint8_images() -> None:
    check_jammable(gym.spaces.Box(-1, 1, (3,)))
    assert is_pixel_image(gym.spaces.Box(0, 255, (80, 80, 3), np.uint8))
    assert not is_pixel_image(gym.spaces.Box(0, 255, (7, 7, 3), np.uint8))
    assert not is_pixel_image(gym.spaces.Discrete(3))
