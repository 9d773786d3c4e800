"""ici_bringup: both ici nodes in one process (``ici-bringup PARAMS.yaml``) or via ``ros2 launch``."""
