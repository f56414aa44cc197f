"""Contact between cars and with the track boundaries, with pymunk 7 shape queries.

Cars are oriented boxes (``length x width``, m) on kinematic pymunk bodies placed at their
global pose ``(X, Y, psi)``; the track boundaries are static segments along the boundary
polylines. Detection moves the bodies and runs ``Space.shape_query`` per car: no physics
step. Shapes touch when their geometries overlap (pymunk's exact polygon/segment test), so
boxes 1 cm apart are not in contact.

The optional bump response (:func:`bump`) resolves a car-car contact by an equal-mass
impulse along pymunk's contact normal and a positional push that separates the boxes.

Every model still alive at interpreter exit is closed by an ``atexit`` hook: pymunk frees a
space through cffi callbacks into Python, and when that happens during interpreter
finalization (a Ray driver's exit keeps the models alive until then) cffi refuses the calls
("@ffi.def_extern() was not called in the current subinterpreter", once per shape) and the
process dies of SIGSEGV. Closing them while the interpreter still runs frees them cleanly.
"""
from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass

import numpy as np
import pymunk

from ..racing.track import Track

__all__ = ["Contact", "ContactModel", "bump"]

_CAR, _BOUNDARY = 0b01, 0b10


@dataclass(frozen=True)
class Contact:
    """One car-car contact: cars ``i < j``, unit ``normal`` from car i towards car j, ``depth`` (m, >= 0)."""

    i: int
    j: int
    normal: np.ndarray
    depth: float


class ContactModel:
    """A pymunk space with the track boundaries and one box per car.

    Args:
        track: the :class:`Track`; its boundary polylines become static segments.
        sizes: ``[(length, width), ...]`` per car (m).
        boundary_ds: spacing of the boundary polyline (m); arcs are approximated by chords
            of this length, off by the sagitta ``ds^2 / (8 r)``: 0.7 mm for the default 5 cm
            on the L track's tightest edge (the inner edge of its right turn, r = 0.47 m).
    """

    def __init__(self, track: Track, sizes, boundary_ds: float = 0.05):
        self.track = track
        self.space = pymunk.Space()
        boundary_filter = pymunk.ShapeFilter(categories=_BOUNDARY, mask=_CAR)
        for line in track.boundaries(boundary_ds):
            for a, b in zip(line[:-1], line[1:]):
                segment = pymunk.Segment(self.space.static_body, tuple(a), tuple(b), 0.0)
                segment.filter = boundary_filter
                self.space.add(segment)
        car_filter = pymunk.ShapeFilter(categories=_CAR, mask=_CAR | _BOUNDARY)
        self.bodies, self.shapes = [], []
        for index, (length, width) in enumerate(sizes):
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            shape = pymunk.Poly.create_box(body, (float(length), float(width)))
            shape.filter = car_filter
            self.space.add(body, shape)
            self.bodies.append(body)
            self.shapes.append(shape)
        self._index = {shape: i for i, shape in enumerate(self.shapes)}
        self._present = [True] * len(self.shapes)
        _LIVE.add(self)

    def close(self) -> None:
        """Free the pymunk space, bodies and shapes now; the model is unusable afterwards."""
        self.space = self.bodies = self.shapes = self._index = None

    def set_poses(self, X, Y, psi) -> None:
        """Place every car's box at its centre ``(X, Y)`` (m) with heading ``psi`` (rad)."""
        for body, x, y, angle in zip(self.bodies, X, Y, psi):
            body.position = (float(x), float(y))
            body.angle = float(angle)
            self.space.reindex_shapes_for_body(body)

    def set_present(self, i: int, present: bool) -> None:
        """Add (``True``) or remove car ``i`` from the world; absent cars touch nothing."""
        if present != self._present[i]:
            if present:
                self.space.add(self.shapes[i])
            else:
                self.space.remove(self.shapes[i])
            self._present[i] = present

    def detect(self, cars) -> tuple[list[Contact], np.ndarray]:
        """Contacts of the given car indices (they must be present).

        Returns:
            ``(contacts, touches_boundary)``: the car-car contacts involving a queried car
            (each pair once) and a boolean array over all cars, True for a queried car
            whose box overlaps a boundary segment.
        """
        touches = np.zeros(len(self.shapes), dtype=bool)
        contacts: dict[tuple[int, int], Contact] = {}
        for i in cars:
            for hit in self.space.shape_query(self.shapes[i]):
                j = self._index.get(hit.shape)
                if j is None:
                    touches[i] = True
                    continue
                key = (min(i, j), max(i, j))
                if key not in contacts:
                    points = hit.contact_point_set.points
                    depth = max(0.0, -min(p.distance for p in points)) if points else 0.0
                    normal = np.array(hit.contact_point_set.normal, dtype=float)
                    contacts[key] = Contact(key[0], key[1], normal if i == key[0] else -normal, depth)
        return list(contacts.values()), touches


_LIVE: weakref.WeakSet[ContactModel] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for model in list(_LIVE):
        model.close()


def bump(states: np.ndarray, contacts, track: Track, v_max, restitution: float = 0.3,
         margin: float = 1e-3) -> np.ndarray:
    """Bump response: separate and deflect cars in contact; returns new states ``(n, 6)``.

    For each contact the two cars (equal masses) exchange an impulse along the contact
    normal with coefficient of restitution ``restitution``; each is pushed out by half the
    penetration depth plus ``margin`` (m). Headings are kept: the new speed is the new
    velocity's component along the heading, clipped to ``[0, v_max]``. Frenet coordinates
    follow from the new position (``s`` stays unwrapped progress).
    """
    out = np.array(states, dtype=float)
    v_max = np.broadcast_to(np.asarray(v_max, dtype=float), (len(out),))
    for c in contacts:
        i, j, n = c.i, c.j, c.normal
        psi = track.heading(out[[i, j], 2]) + out[[i, j], 1]
        heading = np.column_stack([np.cos(psi), np.sin(psi)])
        velocity = out[[i, j], 0:1] * heading
        approach = float((velocity[0] - velocity[1]) @ n)  # > 0 when closing in
        if approach > 0:
            impulse = 0.5 * (1 + restitution) * approach
            velocity[0] -= impulse * n
            velocity[1] += impulse * n
        push = 0.5 * c.depth + margin
        out[i, 4:6] -= push * n
        out[j, 4:6] += push * n
        for row, k in enumerate((i, j)):
            out[k, 0] = np.clip(velocity[row] @ heading[row], 0.0, v_max[k])
            s, e_y, e_psi = track.global_to_frenet(out[k, 4], out[k, 5], psi[row])
            delta_s = float(track.wrap(s - track.wrap(out[k, 2])))
            if track.closed and delta_s > track.length / 2:
                delta_s -= track.length
            out[k, 1:4] = [float(e_psi), out[k, 2] + delta_s, float(e_y)]
    return out

