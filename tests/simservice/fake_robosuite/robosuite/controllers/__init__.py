"""TEST DOUBLE (see robosuite/__init__.py)."""


def load_controller_config(default_controller):
    return {"type": default_controller}
