"""Per-voxel fire-light preparation (no bpy): colour, emission power, medium coefficients,
light lists, placement samples and HRRPUV gradients, handed to the native core as arrays."""
