"""Files in and out: runs (zarr), voxel files (.vox, .npy) and meshes (.glb, .ply, .obj, .stl)."""
