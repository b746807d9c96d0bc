"""Running a diagram: exploration runs and their outputs, walks, the localization trial, the
terrain benchmark (DESIGN.md "Layers"). The diagrams themselves are built in hexdrake.diagrams;
a run reads them through their exported ports.
"""
