"""Multi-robot exploration under localization uncertainty with RL on graphs: the reproduction."""
