"""dhn: model-free control of thermostatically controlled loads on a district-heating network.

Everything installs under this one package: ``dhn.plant_sim`` (the plant), ``dhn.agents`` (the
TCL agents), ``dhn.aggregator`` (bids, clearing, FQI), ``dhn.launch`` (runners and the CLI),
``dhn.bus`` (the zenoh protocol), ``dhn.gym`` (Gymnasium environments). The repository keeps the
first four as top-level folders; pyproject.toml maps them into this namespace.
"""
__version__ = "0.2.0"
