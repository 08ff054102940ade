// The frames binding of shaders/decode.wgsl for 8-bit stacks (RGBA8Uint texels, four pixels
// each); the kernel imports it where `frames16` is not defined.
@group(0) @binding(1) var frames: texture_storage_2d_array<rgba8uint, read>;
