"""The eco-drive controllers' names, importable without torch or numba (the CLI's parser
lists them)."""

CONTROLLERS = ("cc", "pcc", "nn-gearshift", "dp", "dp-route", "nn", "c")
CALIBRATED = ("dp", "dp-route", "nn", "c")  # they have a time weight: run at cc's trip time
