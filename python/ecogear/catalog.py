"""The names of the bundled cycles and routes and their files: a registry with no imports, so
the config (which checks the names it is given) and the loaders (ecogear.cycles,
ecogear.route) can all import it at the top."""

from __future__ import annotations

CAR_CYCLES = ("nedc", "wltc3b", "udds")  # the compact car's (default and paper presets)
# Bundled time traces (data/cycles) and routes along distance (data/routes, or built here),
# each with its source and licence in data/cycles/SOURCE.md.
TRACE_FILES = {"wltc3b": "wltc3b.csv", "udds": "udds.csv", "arb-transient": "arb_transient.csv"}
ROUTE_FILES = {"regional": "regional.vdri", "longhaul-hills": "longhaul_hills.vdri",
               "longhaul-traffic": "longhaul_traffic.vdri"}
# The EPA Phase 2 highway cruise cycles (40 CFR 1037.510): a speed setpoint in mph over the
# grade profile of 40 CFR 1037 Appendix IV along distance.
EPA_CRUISE_MPH = {"epa55": 55.0, "epa65": 65.0}
# The same Appendix IV road driven the other way (its climbs are the descents, up to -5 %),
# at the 65 mph limit: an eco-drive route the network never trains on.
EPA_RETURN = {"epa65-return": 65.0}
ROUTES = (*ROUTE_FILES, *EPA_CRUISE_MPH, *EPA_RETURN)
BUNDLED = ("nedc", *TRACE_FILES, *ROUTES)
