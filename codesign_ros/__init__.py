"""codesign_ros: co-design of soft voxel robots (body and GAT brain) in EvoGym."""
__version__ = "0.1.0"
