"""The text of a URDF file, checked before yourdfpy (and its lxml parser) sees it.

:func:`checked_document` reads the file as :func:`servocon.files.reading.read_regular_file` does (a regular
file, at most :data:`MAX_URDF_BYTES` actually read), parses it with defusedxml, which refuses an entity at its
declaration (expat's declaration handler), before any reference to it is expanded, and checks every numeric
attribute servocon reads (origins, axes, masses, inertias, limits, dynamics): a value that is no number, or is
NaN or infinite, is refused naming its joint or link, the element and the attribute.
"""

from __future__ import annotations

import math
from pathlib import Path

from servocon.exceptions import ModelError
from servocon.files.reading import read_regular_file

__all__ = ["MAX_URDF_BYTES", "NUMERIC_ATTRIBUTES", "checked_document"]

# A 12-joint arm written out is ~20 kB; meshes live in their own files.  Ten megabytes is far beyond any robot.
MAX_URDF_BYTES = 10_000_000
#: (element, attribute) -> how many numbers it holds, for the elements of joints and links servocon reads.
NUMERIC_ATTRIBUTES = {
    ("origin", "xyz"): 3,
    ("origin", "rpy"): 3,
    ("axis", "xyz"): 3,
    ("mass", "value"): 1,
    **{("inertia", name): 1 for name in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")},
    **{("limit", name): 1 for name in ("lower", "upper", "effort", "velocity")},
    ("dynamics", "damping"): 1,
    ("dynamics", "friction"): 1,
    ("mimic", "multiplier"): 1,
    ("mimic", "offset"): 1,
}


def checked_document(path: str | Path) -> bytes:
    """The bytes of the URDF file ``path``, refused with ModelError unless they are safe to hand to yourdfpy.

    Parameters
    ----------
    path : str or Path
        The URDF file.

    Returns
    -------
    bytes
        Its content: a well-formed XML document without entity declarations or external references, whose
        numeric attributes are finite numbers.

    Raises
    ------
    ModelError
        For a file that is missing, not a regular file or too large; XML that is not well formed; an entity
        declaration (naming the entity) or external reference; a numeric attribute that is not a finite
        number (naming the joint or link, the element and the attribute).
    """
    import defusedxml
    from defusedxml import ElementTree

    path = Path(path)
    data = read_regular_file(path, MAX_URDF_BYTES, "URDF file", ModelError)
    try:
        root = ElementTree.fromstring(data, forbid_dtd=False, forbid_entities=True, forbid_external=True)
    except defusedxml.EntitiesForbidden as exc:
        raise ModelError(
            f"URDF file '{path}' declares the XML entities {exc.name} (<!ENTITY {exc.name} ...>); servocon refuses "
            f"entities at their declaration (they can expand to gigabytes). Write their text out."
        ) from None
    except defusedxml.DefusedXmlException as exc:  # external references, unparsed entities
        raise ModelError(f"URDF file '{path}' refers to content outside the file ({exc}); write it out.") from None
    except ElementTree.ParseError as exc:
        raise ModelError(f"URDF file '{path}' is not well-formed XML: {exc}.") from None
    for owner in (*root.iter("joint"), *root.iter("link")):
        for element in owner.iter():
            for attribute, text in element.attrib.items():
                count = NUMERIC_ATTRIBUTES.get((element.tag, attribute))
                if count is not None:
                    _check_numbers(path, owner, element, attribute, text, count)
    for joint in root.iter("joint"):
        _check_mimic(path, joint)
    return data


def _check_mimic(path: Path, joint) -> None:
    """A joint has at most one ``<mimic>``, and it names the joint it follows (``joint="..."``): the relation
    ``q = multiplier q_joint + offset`` becomes a passive constraint (:mod:`servocon.models.urdf.coupling`)."""
    mimics = joint.findall("mimic")
    where = f"URDF file '{path}': joint '{joint.get('name', '?')}'"
    if len(mimics) > 1:
        raise ModelError(f"{where} has {len(mimics)} <mimic> elements; a joint mimics at most one other joint.")
    if mimics and not (mimics[0].get("joint") or "").strip():
        raise ModelError(
            f'{where}: <mimic> has no joint attribute; write <mimic joint="NAME" multiplier="a" offset="b"/> with '
            "the name of the joint it follows."
        )


def _check_numbers(path: Path, owner, element, attribute: str, text: str, count: int) -> None:
    where = f"URDF file '{path}': {owner.tag} '{owner.get('name', '?')}', <{element.tag} {attribute}=\"{text[:80]}\">"
    parts = text.split()
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = None
    if values is None or len(values) != count:
        raise ModelError(f"{where}: {attribute} must be {count} number{'s' if count > 1 else ''}.")
    if not all(math.isfinite(v) for v in values):
        raise ModelError(f"{where}: {attribute} must be finite; NaN and infinity are no values of a robot.")
