// Lit triangle mesh coloured by a per-vertex scalar (viridis with isolines) and its boundary
// edges, rendered offscreen with a depth buffer; `fs_blit` then copies the picture into the
// egui pass inside a paint callback.

struct Uniforms {
    mvp: mat4x4<f32>,
    // rotation part of the view (normals to view space)
    view: mat4x4<f32>,
    // vmin, vmax, isoline steps, 1 when the field is constant/absent (draw grey)
    range: vec4<f32>,
    // boundary colour (sRGB)
    line_color: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct VsIn {
    @location(0) pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) value: f32,
};

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) value: f32,
};

@vertex
fn vs_surface(v: VsIn) -> VsOut {
    var out: VsOut;
    out.clip = u.mvp * vec4<f32>(v.pos, 1.0);
    out.normal = (u.view * vec4<f32>(v.normal, 0.0)).xyz;
    out.value = v.value;
    return out;
}

@vertex
fn vs_line(v: VsIn) -> VsOut {
    var out: VsOut;
    let c = u.mvp * vec4<f32>(v.pos, 1.0);
    // pull lines slightly towards the camera so they win against their own triangles
    out.clip = vec4<f32>(c.xy, c.z - 0.002 * c.w, c.w);
    out.normal = vec3<f32>(0.0, 0.0, 1.0);
    out.value = v.value;
    return out;
}

fn viridis(t_in: f32) -> vec3<f32> {
    let t = clamp(t_in, 0.0, 1.0);
    let c0 = vec3<f32>(0.2777273272234177, 0.005407344544966578, 0.3340998053353061);
    let c1 = vec3<f32>(0.1050930431085774, 1.404613529898575, 1.384590162594685);
    let c2 = vec3<f32>(-0.3308618287255563, 0.214847559468213, 0.09509516302823659);
    let c3 = vec3<f32>(-4.634230498983486, -5.799100973351585, -19.33244095627987);
    let c4 = vec3<f32>(6.228269936347081, 14.17993336680509, 56.69055260068105);
    let c5 = vec3<f32>(4.776384997670288, -13.74514537774601, -65.35303263337234);
    let c6 = vec3<f32>(-5.435455855934631, 4.645852612178535, 26.3124352495832);
    return c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * (c5 + t * c6)))));
}

@fragment
fn fs_surface(in: VsOut) -> @location(0) vec4<f32> {
    let span = max(u.range.y - u.range.x, 1e-12);
    let t = (in.value - u.range.x) / span;
    var rgb = viridis(t);
    if (u.range.w > 0.5) {
        rgb = vec3<f32>(0.75, 0.75, 0.78);
    } else if (u.range.z >= 2.0) {
        let s = t * u.range.z;
        let fw = max(fwidth(s), 1e-6);
        let dist = min(fract(s), 1.0 - fract(s)) / fw;
        let line = 1.0 - smoothstep(0.4, 1.4, dist);
        rgb = mix(rgb, rgb * 0.25, line * 0.85);
    }
    // two-sided headlight plus a little ambient
    let n = normalize(in.normal);
    let light = normalize(vec3<f32>(0.3, 0.5, 1.0));
    let diffuse = abs(dot(n, light));
    let shade = 0.3 + 0.7 * diffuse;
    return vec4<f32>(rgb * shade, 1.0);
}

@fragment
fn fs_line(in: VsOut) -> @location(0) vec4<f32> {
    return vec4<f32>(u.line_color.rgb, 1.0);
}

// ---- blit of the offscreen picture into the egui pass ----

struct BlitParams {
    size: vec2<f32>,
    srgb_target: f32,
    _pad: f32,
};

@group(0) @binding(1) var picture: texture_2d<f32>;
@group(0) @binding(2) var<uniform> blit: BlitParams;

struct BlitOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_blit(@builtin(vertex_index) i: u32) -> BlitOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var out: BlitOut;
    out.pos = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    out.uv = vec2<f32>(x, y);
    return out;
}

fn srgb_to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

@fragment
fn fs_blit(in: BlitOut) -> @location(0) vec4<f32> {
    let p = clamp(vec2<i32>(in.uv * blit.size), vec2<i32>(0), vec2<i32>(blit.size) - vec2<i32>(1));
    var c = textureLoad(picture, p, 0);
    if (blit.srgb_target > 0.5) {
        c = vec4<f32>(srgb_to_linear(c.rgb), c.a);
    }
    return c;
}
