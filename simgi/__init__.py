"""simgi: synthetic capsule-endoscopy sequences with exact geometry.

Data flows one way (see DESIGN.md): config -> anatomy -> peristalsis / trajectory -> render
(the Mitsuba adapter, :mod:`simgi.mitsuba`) -> sensor -> dataset.
"""

__version__ = "0.1.0"
