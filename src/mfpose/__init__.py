"""mfpose: learn to track the 6-DoF pose of an unseen object from RGB, with no 3D model and no labels."""
__version__ = "0.1.0"
