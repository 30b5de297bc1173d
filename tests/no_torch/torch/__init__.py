"""A stand-in for PyTorch on the tests' path (tests/conftest.py puts this folder first on ``sys.path`` and
``PYTHONPATH``): the project never imports PyTorch, so any import of it in a test or a CLI the tests start fails."""

raise RuntimeError("xsrl-jax imported PyTorch (the tests' stand-in torch, tests/no_torch/torch): no code path of the "
                   "project may import or call it")
