"""The mission's survey area as an operator gets it: ``mission.area``, loaded, or a ParamError.

Every operator that needs the water (the simulator, the pilot, the planners)
calls :func:`area_of` with its ``self.mission`` in ``start()`` and with the
``mission`` its ``check`` receives, so ``oboat check`` reports a missing or
bad area at the dataflow's ``mission:`` line, naming the operator. The
loader is :func:`operators.domain.area.load_area`.
"""

from __future__ import annotations

from oboat.operator import MissionContext, ParamError
from operators.domain.area import LAKE_NAMES, Area, load_area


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
