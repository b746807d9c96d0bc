"""hexdrake: autonomous exploration of unknown rough terrain by a hexapod walking robot in Drake.

The pure layers (terrain, locomotion, localization, mapping, planning) import no pydrake;
systems/ and diagrams/ wrap them as Drake LeafSystems and Diagrams.
"""

__version__ = "0.1.0"
