"""The five Panda tasks as tables v1 measured them, frozen under ``<task>_v1`` names.

The default tasks (``push_box``, ...) follow RLBench2 (``docs/tasks.md``); these keep the easier v1
scenes (placement within +/-2 cm, lighter objects, looser success checks) so that tables v1 and the
recipe-search cells run on v1 stay reproducible. They are not changed any more.
"""
