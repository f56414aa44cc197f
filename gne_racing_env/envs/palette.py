"""One colour per car, shared by every figure and GIF: ``car_i`` has the same colour everywhere.

The colours are matplotlib's ``tab10`` (``car_0`` blue, ``car_1`` orange, ``car_2`` green,
``car_3`` purple, ``car_4`` brown, ``car_5`` pink, cycled), each with a sequential colormap of
the same hue for figures that shade a car's curves by a parameter (the alpha sweeps).
"""
from __future__ import annotations

__all__ = ["CAR_COLORS", "CAR_COLORMAPS", "car_color", "car_color_mpl", "car_colormap", "car_index"]

#: RGB (0-255) per car index, cycled.
CAR_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194))
#: Matplotlib sequential colormap of the same hue, per car index, cycled.
CAR_COLORMAPS = ("Blues", "Oranges", "Greens", "Purples", "copper", "RdPu")


def car_index(car: int | str) -> int:
    """The index of ``car`` given as an index or a name ``car_<i>``."""
    if isinstance(car, str):
        prefix, _, number = car.rpartition("_")
        if prefix != "car" or not number.isdigit():
            raise ValueError(f"car names are car_<index>, got {car!r}")
        return int(number)
    return int(car)


def car_color(car: int | str) -> tuple[int, int, int]:
    """RGB (0-255) of a car (index or ``car_<i>``)."""
    return CAR_COLORS[car_index(car) % len(CAR_COLORS)]


def car_color_mpl(car: int | str) -> tuple[float, float, float]:
    """The same colour as matplotlib wants it (RGB in [0, 1])."""
    return tuple(c / 255 for c in car_color(car))


def car_colormap(car: int | str) -> str:
    """Name of the car's sequential matplotlib colormap."""
    return CAR_COLORMAPS[car_index(car) % len(CAR_COLORMAPS)]
