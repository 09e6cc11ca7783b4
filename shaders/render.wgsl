// Robot rasteriser: depth-tested triangles at a pinhole camera's exact intrinsics.
//
// Vertices live in their slot's frame (a robot link, or a prop's unit shape); the slot
// table moves them into the camera frame (OpenCV axes: x right, y down, z forward).
// Projection: a camera point (x, y, z) lands at pixel (fx x/z + cx, fy y/z + cy) with pixel
// i's centre at coordinate i (OpenCV), i.e. framebuffer coordinate u + 0.5.
// With MSAA, two passes: vs_main + fs_rgb (lit colour, MSAA target) and vs_label +
// fs_label (slot mask id and camera depth in metres, single-sample targets). Without, one:
// vs_all + fs_all writes all three.

struct Camera {
    // (2 fx / W, 2 (cx + 0.5) / W - 1, -2 fy / H, 1 - 2 (cy + 0.5) / H)
    proj: vec4<f32>,
    // (near, far) metres, (width, height) pixels
    range: vec4<f32>,
    // ambient light colour (rgb)
    ambient: vec4<f32>,
    // direction towards each light in the camera frame (xyz)
    light_dir: array<vec4<f32>, 4>,
    // colour times intensity of each light (rgb)
    light_col: array<vec4<f32>, 4>,
    // (number of lights, -, -, -)
    counts: vec4<u32>,
}

struct Slot {
    // slot frame -> camera frame
    model: mat4x4<f32>,
    // inverse transpose of model's linear part (columns 0..2)
    normal: mat4x4<f32>,
    // (albedo multiplier rgb, specular strength)
    tint: vec4<f32>,
    // (shininess, paint share: albedo mixed from the mesh colour x tint toward tint, -, -)
    shade: vec4<f32>,
    // (mask id, -, -, -); 0 = background
    id: vec4<u32>,
}

@group(0) @binding(0) var<uniform> cam: Camera; // camera and lights
@group(0) @binding(1) var<storage, read> slots: array<Slot>; // per-slot transforms and looks

struct VertexIn {
    @location(0) pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec3<f32>,
    @location(3) slot: u32,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) n_cam: vec3<f32>,
    // albedo rgb (8 bits each) and slot index (top 8 bits): flat, since a colour is constant
    // over each material's faces, and packed, since every varying costs lavapipe setup time
    @location(1) @interpolate(flat) look: u32,
}

fn clip_of(p: vec3<f32>) -> vec4<f32> {
    let near = cam.range.x;
    let far = cam.range.y;
    return vec4<f32>(
        cam.proj.x * p.x + cam.proj.y * p.z,
        cam.proj.z * p.y + cam.proj.w * p.z,
        (p.z - near) * far / (far - near),
        p.z,
    );
}

// The colour pass's vertex work, shared by vs_main and vs_all (entry points cannot call
// each other).
fn colour_vertex(v: VertexIn, inst: u32) -> VertexOut {
    // props are drawn with first_instance = their slot; the robot with instance 0
    let k = select(v.slot, inst, inst != 0u);
    let s = slots[k];
    let p = (s.model * vec4<f32>(v.pos, 1.0)).xyz;
    var out: VertexOut;
    out.clip = clip_of(p);
    out.n_cam = (s.normal * vec4<f32>(v.normal, 0.0)).xyz;
    let albedo = clamp(mix(v.color * s.tint.xyz, s.tint.xyz, s.shade.y), vec3<f32>(0.0), vec3<f32>(1.0));
    out.look = (pack4x8unorm(vec4<f32>(albedo, 0.0)) & 0xffffffu) | (min(k, 255u) << 24u);
    return out;
}

@vertex
fn vs_main(v: VertexIn, @builtin(instance_index) inst: u32) -> VertexOut {
    return colour_vertex(v, inst);
}

// The camera-frame point of a fragment, from its framebuffer position and depth (the
// inverse of clip_of), so that it need not be interpolated.
fn camera_point(frag: vec4<f32>) -> vec3<f32> {
    let near = cam.range.x;
    let far = cam.range.y;
    let z = near * far / (far - frag.z * (far - near));
    let ndc = vec2<f32>(2.0 * frag.x / cam.range.z - 1.0, 1.0 - 2.0 * frag.y / cam.range.w);
    return vec3<f32>((ndc.x - cam.proj.y) / cam.proj.x * z, (ndc.y - cam.proj.w) / cam.proj.z * z, z);
}

// Lit colour of a robot or prop fragment: two-sided Blinn-Phong under the frame's lights.
fn shade(frag: vec4<f32>, n_cam: vec3<f32>, look: u32) -> vec4<f32> {
    let view = normalize(-camera_point(frag));
    var n = normalize(n_cam);
    // two-sided: meshes need not be closed or consistently wound
    if (dot(n, view) < 0.0) {
        n = -n;
    }
    let albedo = unpack4x8unorm(look).xyz;
    let s = slots[look >> 24u];
    let spec = s.tint.w;
    let shininess = max(s.shade.x, 1.0);
    var diffuse = cam.ambient.xyz;
    var specular = vec3<f32>(0.0);
    let count = min(cam.counts.x, 4u);
    for (var i = 0u; i < count; i = i + 1u) {
        let l = normalize(cam.light_dir[i].xyz);
        let c = cam.light_col[i].xyz;
        let nl = max(dot(n, l), 0.0);
        diffuse = diffuse + c * nl;
        if (nl > 0.0) {
            let h = normalize(l + view);
            specular = specular + c * spec * pow(max(dot(n, h), 0.0), shininess);
        }
    }
    let rgb = clamp(albedo * diffuse + specular, vec3<f32>(0.0), vec3<f32>(1.0));
    // alpha 1 on the robot; the MSAA resolve turns it into coverage for compositing
    return vec4<f32>(rgb, 1.0);
}

@fragment
fn fs_rgb(f: VertexOut) -> @location(0) vec4<f32> {
    return shade(f.clip, f.n_cam, f.look);
}

struct LabelVertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) z: f32,
    @location(1) @interpolate(flat) id: u32,
}

// The label pass needs only depth and id: fewer varyings, cheaper triangle setup.
@vertex
fn vs_label(v: VertexIn, @builtin(instance_index) inst: u32) -> LabelVertexOut {
    let s = slots[select(v.slot, inst, inst != 0u)];
    let p = (s.model * vec4<f32>(v.pos, 1.0)).xyz;
    var out: LabelVertexOut;
    out.clip = clip_of(p);
    out.z = p.z;
    out.id = s.id.x;
    return out;
}

struct LabelOut {
    @location(0) id: u32,
    @location(1) depth: f32,
}

@fragment
fn fs_label(f: LabelVertexOut) -> LabelOut {
    var out: LabelOut;
    out.id = f.id;
    out.depth = f.z;
    return out;
}

// Single-sample images in one pass (lavapipe's cost is per triangle, so one geometry pass
// instead of two nearly halves a frame): colour, mask id and camera depth together.
struct AllVertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) n_cam: vec3<f32>,
    @location(1) z: f32,
    @location(2) @interpolate(flat) look: u32,
}

@vertex
fn vs_all(v: VertexIn, @builtin(instance_index) inst: u32) -> AllVertexOut {
    let m = colour_vertex(v, inst);
    var out: AllVertexOut;
    out.clip = m.clip;
    out.n_cam = m.n_cam;
    out.look = m.look;
    // camera z = the clip w of clip_of
    out.z = m.clip.w;
    return out;
}

struct AllOut {
    @location(0) rgb: vec4<f32>,
    @location(1) id: u32,
    @location(2) depth: f32,
}

@fragment
fn fs_all(f: AllVertexOut) -> AllOut {
    var out: AllOut;
    out.rgb = shade(f.clip, f.n_cam, f.look);
    out.id = slots[f.look >> 24u].id.x;
    out.depth = f.z;
    return out;
}
