"""Mission and safety manager: the pure state machine (:mod:`services.mission.core`), its bus
node (:mod:`services.mission.node`), the flight evaluation (:mod:`services.mission.evaluate`)
and ``adit mission`` (:mod:`services.mission.commands`)."""

from services.mission.core import MissionCore, MissionInputs, MissionOutput, MissionParams

__all__ = ["MissionCore", "MissionInputs", "MissionOutput", "MissionParams"]
