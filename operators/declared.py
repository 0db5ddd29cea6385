"""The mission's declarations as an operator gets them: loaded, or a ParamError.

Every operator that needs the water (the simulator, the pilot, the planners)
or the boat (the simulator, the pilot, the motor driver) calls
:func:`area_of` / :func:`boat_of` with its ``self.mission`` in ``start()``
and with the ``mission`` its ``check`` receives, so ``oboat check`` reports a
missing or bad declaration at the dataflow's ``mission:`` line, naming the
operator. The loaders are :func:`operators.domain.area.load_area` and
:func:`operators.domain.boat.load_boat`.
"""

from __future__ import annotations

from oboat.operator import MissionContext, ParamError
from operators.domain.area import LAKE_NAMES, Area, load_area
from operators.domain.boat import Boat, BoatError, load_boat


def area_of(mission: MissionContext) -> Area:
    """The area ``mission.area`` declares (a simulator lake is shaped by ``mission.seed``).

    Raises
    ------
    ParamError
        On ``mission.area`` when the mission declares none or it does not load.
    """
    if mission.area is None:
        raise ParamError("mission.area", "no survey area declared "
                         f"({', '.join(LAKE_NAMES)} or a .geojson path)")
    try:
        return load_area(mission.area, mission.seed)
    except ValueError as exc:
        raise ParamError("mission.area", str(exc)) from None


def boat_of(mission: MissionContext, own: str = "") -> Boat:
    """The boat ``mission.boat`` declares (None: the shipped one), or the operator's ``own``.

    ``own`` is an operator's deliberate boat of its own (the simulator's
    ``boat`` parameter); the error then points at that parameter.

    Raises
    ------
    ParamError
        On ``mission.boat`` (or ``boat``) when the file does not load.
    """
    field, path = ("boat", own) if own else ("mission.boat", mission.boat)
    try:
        return load_boat(path)
    except BoatError as exc:
        raise ParamError(field, str(exc)) from None
