"""robosuite objects from a few lines of MJCF (for articulated or multi-geom task objects).

:func:`xml_object` wraps a ``<body name="object">`` subtree in robosuite's object file convention,
writes it to a private temporary file (robosuite's loader reads files) and returns a
``MujocoXMLObject``; every name inside gets the object's prefix (``<name>_``) and the top body is
``<name>_main``. Collision geoms (group 0) are duplicated as visual geoms (group 1) by robosuite.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

_TEMPLATE = """<mujoco model="{name}">
  <worldbody>
    <body>
      {body}
      <site rgba="0 0 0 0" size="0.005" pos="0 0 -0.05" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.05" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.05 0.05 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
"""


def xml_object(name: str, body: str, free: bool = True):
    """A robosuite object named ``name`` from the MJCF ``body`` (a ``<body name="object">`` element)."""
    from robosuite.models.objects import MujocoXMLObject  # robosuite, for the Panda tasks only (slow to import)

    directory = Path(tempfile.mkdtemp(prefix="kstar_obj_"))
    path = directory / f"{name}.xml"
    path.write_text(_TEMPLATE.format(name=name, body=body))
    joints = [dict(type="free", damping="0.0005")] if free else None
    obj = MujocoXMLObject(str(path), name=name, joints=joints, obj_type="all", duplicate_collision_geoms=True)
    path.unlink()
    directory.rmdir()
    return obj
