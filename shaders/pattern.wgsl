// Renders one GCLS projector frame. Each invocation writes one u32 holding four consecutive
// 8-bit pixels (row-major, little-endian). CPU twin: src/pattern/cpu.rs.
// Conventions: see src/pattern/mod.rs.

// Must be kept in sync with `PatternRenderParams` in src/pattern/params.rs.
struct Params {
    width: u32,          // projector width (px)
    height: u32,         // projector height (px)
    kind: u32,           // KIND_WHITE, KIND_BLACK, KIND_GRAY or KIND_LINE
    axis: u32,           // 0 columns, 1 rows
    bit: u32,            // gray bit (0 = least significant)
    inverse: u32,        // 1 for the inverse gray frame
    unit_px: u32,        // projector px per gray step
    period_px: u32,      // line period (px)
    line_width_px: u32,  // line width (px)
    offset_px: u32,      // line offset of this frame (px), < period
    level_on: u32,       // 8-bit level of lit pixels
    level_off: u32,      // 8-bit level of unlit pixels
    row0: u32,           // first projector row of this band
    words: u32,          // u32 words in this band
    grid_width: u32,     // invocations per dispatch row (workgroups.x * 64)
    _pad: u32,
};

// Frame kinds; must match `KIND_*` in src/pattern/params.rs (checked by tests/shaders.rs).
const KIND_WHITE: u32 = 0u;
const KIND_BLACK: u32 = 1u;
const KIND_GRAY: u32 = 2u;
const KIND_LINE: u32 = 3u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> out_words: array<u32>;

fn is_lit(x: u32, y: u32) -> bool {
    var coord = x;
    if (params.axis == 1u) {
        coord = y;
    }
    switch params.kind {
        case KIND_WHITE: { return true; }
        case KIND_BLACK: { return false; }
        case KIND_GRAY: {
            let s = coord / params.unit_px;
            let g = s ^ (s >> 1u);
            return (((g >> params.bit) & 1u) == 1u) != (params.inverse == 1u);
        }
        default: { // KIND_LINE
            let p = params.period_px;
            return (coord + p - params.offset_px) % p < params.line_width_px;
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let word = gid.x + gid.y * params.grid_width;
    if (word >= params.words) {
        return;
    }
    var packed = 0u;
    for (var i = 0u; i < 4u; i = i + 1u) {
        let pixel = word * 4u + i;
        let x = pixel % params.width;
        let y = params.row0 + pixel / params.width;
        var level = params.level_off;
        if (is_lit(x, y)) {
            level = params.level_on;
        }
        packed = packed | ((level & 0xffu) << (8u * i));
    }
    out_words[word] = packed;
}
