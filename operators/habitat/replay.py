"""A recorded mission's habitat inputs, fed again to the habitat logic with other parameters.

:func:`replay_store` reads a mission store (the shore's) and feeds a
:class:`~operators.habitat.mission.HabitatMission` what the live operator
heard, in mission-time order: fixes (``sensor/gps``), water samples
(``sensor/water``), the sounder's messages (``sensor/sonar``: pings, which
the detector reads again when ``params.detect_from_pings``, depths and fish
events), mission status (``state/mission``) and ROI sets (``plan/rois``). The stage-1 and refined fits run as they did live. The
boat's route does not depend on the refined model (it is fitted after
stage 2), so refitting one mission with other refined-fit parameters
(``refit_weights``, ...) compares them on the very same samples.
"""

from __future__ import annotations

from pathlib import Path
from typing import Union

from oboat.messages import Depth, EchoPing, FishEvent, GpsFix, MissionStatus, RoiSet, WaterSample

from .mission import HabitatMission, HabitatParams

#: The keys read (after ``oboat/<boat>/``).
KEYS = frozenset({"sensor/gps", "sensor/water", "sensor/sonar", "state/mission", "plan/rois"})


def replay_store(db: Union[str, Path], params: HabitatParams, *, boat: str = "b1",
                 seed: int = 0, until_final: bool = False) -> HabitatMission:
    """The habitat logic after hearing a stored mission again (its fits done).

    Parameters
    ----------
    db : a mission store holding the keys above (the shore store of a run).
    params : the habitat parameters to refit with.
    boat : the boat whose messages are read.
    seed : the habitat operator's seed (CV shuffling and map draws).
    until_final : stop once the refined fit is done, so that the samples held
        are those it was fitted on (what came later, on the way home, is not).
    """
    from operators.recorder.store import MissionStore

    store = MissionStore(db, readonly=True)
    try:
        recs = [r.msg for r in store.records(boat=boat)
                if "/".join(r.key.split("/")[2:]) in KEYS]
    finally:
        store.close()
    mission = HabitatMission(params, boat, seed=seed)
    for msg in recs:  # in time order, then arrival order
        if isinstance(msg, GpsFix):
            mission.add_fix(msg)
        elif isinstance(msg, WaterSample):
            mission.add_water(msg)
        elif isinstance(msg, (FishEvent, EchoPing, Depth)):
            mission.add_sonar(msg)
        elif isinstance(msg, MissionStatus):
            mission.on_status(msg, msg.t)
        elif isinstance(msg, RoiSet):
            mission.set_rois(msg, msg.t)
        if until_final and mission.final_done:
            break
    return mission
