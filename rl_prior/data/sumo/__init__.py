"""Urban signalised traffic from SUMO (Eclipse SUMO, from PyPI: ``eclipse-sumo``, ``libsumo``, ``sumolib``).

- ``networks``: the fixed, versioned default layouts (netgenerate + netconvert) and the OpenStreetMap import;
- ``netfile`` / ``lanegraph``: a ``.net.xml`` read and converted to the library's ``LaneGraph``;
- ``demand``: vehicle types, violators and routes with a configured turning share, on the lanes and turns each
  vehicle class may use;
- ``simulation``: one long run in process via libsumo, recorded at 10 Hz;
- ``live``: that run held open and driven step by step (the closed-loop episodes);
- ``scenarios``: the recording cut into AV2-like ``Scenario``s with per-track violator labels;
- ``generate``: seed -> scenarios, per-process reuse, parallel generation; ``config``: ``SumoConfig`` (with
  ``DriverConfig``, and the named sources ``uncalibrated`` / ``calibrated``);
- ``calibration``: the parameters and objective of the search that fits the source to real scenes.
"""

from rl_prior.data.sumo.config import DriverConfig, SumoConfig
from rl_prior.data.sumo.generate import Generated, generate_scenarios, load_network, load_scenario, simulate
from rl_prior.data.sumo.networks import DEFAULT_LAYOUTS, LAYOUTS, NETWORK_VERSION, build_layout, import_osm
from rl_prior.data.sumo.tools import SumoError, SumoNotInstalledError

__all__ = [
    "DEFAULT_LAYOUTS",
    "DriverConfig",
    "LAYOUTS",
    "NETWORK_VERSION",
    "Generated",
    "SumoConfig",
    "SumoError",
    "SumoNotInstalledError",
    "build_layout",
    "generate_scenarios",
    "import_osm",
    "load_network",
    "load_scenario",
    "simulate",
]
