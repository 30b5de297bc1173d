"""What every trainer shares: the epoch loop (runner), run directories, resume, checkpoints, the run log, the
compile cache, device placement, the host-stepped env adapter; and the XSRL and RAE trainers on top of them."""
