// The frames binding of shaders/decode.wgsl for 16-bit stacks (RGBA16Uint texels, four pixels
// each); the kernel imports it where `frames16` is defined.
@group(0) @binding(1) var frames: texture_storage_2d_array<rgba16uint, read>;
