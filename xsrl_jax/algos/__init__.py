"""The algorithms alone (init / step / epoch / metrics; no run directories, no env names): XSRL, its reset rule,
the RAE baseline, SAC's settings and networks."""
