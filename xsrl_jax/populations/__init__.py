"""Populations: the vmapped epoch of M members for XSRL, RAE and SAC, each member writing a solo run's directory."""
