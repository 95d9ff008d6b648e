// The GPU tracer's surfaces and new rays (docs/algorithms.md §14): ports of the
// CPU tracer's primitives (surfaces.rs, world.rs), its ray creation
// (TraceRay::new), its shading and spawning at a surface (kernel::shade)
// and its settling of a ray after a stretch of marching (kernel::settle).
// The effect stages are compiled in only where the scene calls for them:
// SHADOWS, REFLECTION and REFRACTION are specialization constants set from
// the scene's Effects, so a variant without mirrors has no reflection code.
// Included by trace_walk.comp after trace_volume.glsl.
#ifndef TRACE_SURFACE_GLSL
#define TRACE_SURFACE_GLSL

const float SHADOW_MIN_TRANSMITTANCE = 1e-3;

struct Hit {
    float t;
    vec3 n;     // unit, facing the ray
};

vec3 facing(vec3 n, vec3 d) {
    return dot(n, d) > 0.0 ? -n : n;
}

bool hit_plane(vec3 o, vec3 d, vec3 point, vec3 normal, out Hit h) {
    float denom = dot(normal, d);
    if (denom == 0.0) {
        return false;
    }
    precise float t = dot(point - o, normal) / denom;
    h.t = t;
    h.n = facing(normal, d);
    return t > 0.0 && !isinf(t) && !isnan(t);
}

bool hit_rectangle(vec3 o, vec3 d, vec3 corner, vec3 u, vec3 v, out Hit h) {
    vec3 c = cross(u, v);
    float len = length(c);
    vec3 n = len > 0.0 ? c / len : vec3(0.0);
    if (!hit_plane(o, d, corner, n, h)) {
        return false;
    }
    precise vec3 q = o + h.t * d - corner;
    float a = dot(q, u) / dot(u, u);
    float b = dot(q, v) / dot(v, v);
    return a >= 0.0 && a <= 1.0 && b >= 0.0 && b <= 1.0;
}

// The stable quadratic of surfaces::sphere.
bool hit_sphere(vec3 o, vec3 d, vec3 center, float radius, out Hit h) {
    vec3 oc = o - center;
    float b = dot(oc, d);
    precise vec3 perp = oc - b * d;
    float disc = radius * radius - dot(perp, perp);
    if (disc < 0.0) {
        return false;
    }
    float c = dot(oc, oc) - radius * radius;
    float sq = sqrt(disc);
    float q = -(b + (b >= 0.0 ? sq : -sq));
    float t0 = q != 0.0 ? q : -b - sq;
    float t1 = q != 0.0 ? c / q : -b + sq;
    if (t0 > t1) {
        float x = t0;
        t0 = t1;
        t1 = x;
    }
    float t;
    if (t0 > 0.0) {
        t = t0;
    } else if (t1 > 0.0) {
        t = t1;
    } else {
        return false;
    }
    vec3 n = (o + t * d - center) / radius;
    float nl = length(n);
    h.t = t;
    h.n = facing(nl > 0.0 ? n / nl : vec3(0.0), d);
    return true;
}

bool hit_box(vec3 o, vec3 d, vec3 lo, vec3 hi, out Hit h) {
    float t0 = -1.0 / 0.0;
    float t1 = 1.0 / 0.0;
    uint a0 = 0u;
    uint a1 = 0u;
    for (uint a = 0u; a < 3u; a++) {
        if (d[a] == 0.0) {
            if (o[a] < lo[a] || o[a] > hi[a]) {
                return false;
            }
            continue;
        }
        float ta = (lo[a] - o[a]) / d[a];
        float tb = (hi[a] - o[a]) / d[a];
        if (min(ta, tb) > t0) {
            t0 = min(ta, tb);
            a0 = a;
        }
        if (max(ta, tb) < t1) {
            t1 = max(ta, tb);
            a1 = a;
        }
    }
    if (t0 > t1) {
        return false;
    }
    uint axis;
    if (t0 > 0.0) {
        h.t = t0;
        axis = a0;
    } else if (t1 > 0.0) {
        h.t = t1;
        axis = a1;
    } else {
        return false;
    }
    vec3 n = vec3(0.0);
    n[axis] = 1.0;
    h.n = facing(n, d);
    return true;
}

// Shape::hit.
bool hit_object(uint i, vec3 o, vec3 d, out Hit h) {
    SceneObject ob = objects[i];
    switch (ob.info.x) {
    case 0u:
        return hit_plane(o, d, ob.a.xyz, ob.b.xyz, h);
    case 1u:
        if (ob.info.z == 0u && dot(cross(ob.b.xyz, ob.c.xyz), d) >= 0.0) {
            return false; // from behind (or edge-on): not there
        }
        return hit_rectangle(o, d, ob.a.xyz, ob.b.xyz, ob.c.xyz, h);
    case 2u:
        return hit_sphere(o, d, ob.a.xyz, ob.a.w, h);
    default:
        return hit_box(o, d, ob.a.xyz, ob.b.xyz, h);
    }
}

// World::nearest_hit: the object hit first (NO_HIT: none).
uint nearest_hit(vec3 o, vec3 d, out Hit best) {
    uint found = NO_HIT;
    best.t = 1.0 / 0.0;
    best.n = vec3(0.0);
    for (uint i = 0u; i < sh.counts.x; i++) {
        Hit h;
        if (hit_object(i, o, d, h) && (found == NO_HIT || h.t < best.t)) {
            best = h;
            found = i;
        }
    }
    return found;
}

// Shape::contains: inside a closed shape (never for open ones).
bool object_contains(uint i, vec3 q) {
    SceneObject ob = objects[i];
    if (ob.info.x == 2u) {
        vec3 e = q - ob.a.xyz;
        return dot(e, e) < ob.a.w * ob.a.w;
    }
    if (ob.info.x == 3u) {
        return all(greaterThan(q, ob.a.xyz)) && all(lessThan(q, ob.b.xyz));
    }
    return false;
}

// surfaces::leave: the origin of a ray leaving a surface at q (normal n)
// along d, offset 2⁻¹⁶·max(|q|∞, extent) to the side it travels into.
vec3 leave_origin(vec3 q, vec3 n, vec3 d) {
    vec3 side = dot(d, n) >= 0.0 ? n : -n;
    vec3 aq = abs(q);
    float eps = max(max(max(aq.x, aq.y), aq.z), sh.misc.y) * (1.0 / 65536.0);
    precise vec3 origin = q + side * eps;
    return origin;
}

// World::transmission: the product of `transmit` over the surfaces
// crossed within `dist` (0 once an opaque one is in the way).
float transmission(vec3 o, vec3 d, float dist) {
    float left = dist;
    float factor = 1.0;
    for (uint guard = 0u; guard < 32u; guard++) {
        Hit h;
        uint i = nearest_hit(o, d, h);
        if (i == NO_HIT || h.t >= left) {
            return factor;
        }
        factor *= materials[objects[i].info.y].k.z;
        if (factor <= 0.0) {
            return 0.0;
        }
        vec3 next = leave_origin(o + h.t * d, h.n, d);
        left -= dot(next - o, d);
        o = next;
    }
    return factor;
}

// CellGrid::index: the cell along axis a of coordinate x for a ray moving
// with component d (the ownership rule); false outside.
bool grid_index(uint a, float x, float d, out uint k) {
    float lo = p.lo[a];
    float hi = p.hi[a];
    if (x < lo || x > hi || (x == hi && d > 0.0) || (x == lo && d < 0.0)) {
        return false;
    }
    precise float size = (hi - lo) / float(p.n[a]);
    precise float f = (x - lo) / size;
    k = min(uint(f), p.n[a] - 1u);
    while (k > 0u && x < cell_plane(a, k)) {
        k -= 1u;
    }
    while (k + 1u < p.n[a] && x >= cell_plane(a, k + 1u)) {
        k += 1u;
    }
    if (k > 0u && x == cell_plane(a, k) && d < 0.0) {
        k -= 1u;
    }
    return true;
}

// CellGrid::place.
uint grid_place(vec3 q, vec3 d) {
    uvec3 k;
    for (uint a = 0u; a < 3u; a++) {
        uint ka;
        if (!grid_index(a, q[a], d[a], ka)) {
            return OUTSIDE;
        }
        k[a] = ka;
    }
    return cell_flat(k);
}

// CellGrid::entry: where a ray from outside enters the grid's box, the
// point snapped onto it.
bool grid_entry(vec3 o, vec3 d, out float t0, out float t1, out vec3 q) {
    if (!box_clip(p.lo.xyz, p.hi.xyz, o, d, t0, t1) || t0 < 0.0 || t0 >= t1) {
        return false;
    }
    precise vec3 e = o + t0 * d;
    q = clamp(e, p.lo.xyz, p.hi.xyz);
    return true;
}

// Queues ray s in place c (a cell, or the outside region): a change of
// cell makes a cell-tree node, as the CPU tracer's merge does.
void route(uint s, uint c) {
    if (c == OUTSIDE) {
        push_exit(s, sh.slots.x);
        return;
    }
    uint tag = ids[s].a.x;
    if (tag == ROOT || tree_node[tag].x != c) {
        ids[s].a.x = tree_enter(tag, c);
    }
    push_exit(s, c);
}

// What a ray's step in a place came to (see trace_walk.comp's main).
const uint STEP_DONE = 0u;    // finished
const uint STEP_MOVES = 1u;   // goes on to another place
const uint STEP_SURFACE = 2u; // ends on a surface: shaded, spawning
const uint STEP_WAVE = 3u;    // stays in its cell for the next batch (the wave was full)

// A surface point: where, the unit normal facing the incoming ray, the
// material, and the indices of refraction either side.
struct Surface {
    vec3 q;
    vec3 n;
    uint m;
    float n1;
    float n2;
};

// No child: the end of a chain of spawned rays.
const uint NO_CHILD = 0xffffffffu;

// TraceRay::new for a ray spawned for `pixel` with cell-tree tag `tag`
// (its parent's): a ray slot, the volume interval, the nearest surface
// (shadow rays: the light), the early-termination threshold and the first
// sample. Its starting place goes in place[] and the slot is linked into
// a chain of new rays (path_of[].x, which the tracer's march
// does not otherwise use) for main to queue it. A shadow ray whose light
// is hidden by opaque geometry (`geo` = 0) is created and finished at
// once, with no slot.
void spawn(uint tag, uint pixel, vec3 o, vec3 d, uint kind, uint depth, uint64_t id,
           vec3 weight, float light_dist, float geo, inout uint chain) {
    atomicAdd(created_k[kind], 1u);
    if (kind == KIND_SHADOW && geo <= 0.0) {
        atomicAdd(finished_k[kind], 1u);
        return;
    }
    uint s = take_slot();
    if (s == NO_SLOT) {
        return;
    }
    uint place_at = grid_place(o, d);
    float box_in = 1.0 / 0.0;
    float box_out = -1.0 / 0.0;
    bool entered = true;
    float t0, t1;
    if (place_at != OUTSIDE) {
        if (box_clip(p.lo.xyz, p.hi.xyz, o, d, t0, t1)) {
            box_in = max(t0, 0.0);
            box_out = t1;
        }
    } else {
        vec3 q;
        if (grid_entry(o, d, t0, t1, q)) {
            box_in = t0;
            box_out = t1;
            entered = false;
        }
    }
    Hit h;
    uint hit = NO_HIT;
    float t_end = light_dist;
    h.n = vec3(0.0);
    if (kind != KIND_SHADOW) {
        hit = nearest_hit(o, d, h);
        t_end = h.t;
    }
    float stop;
    if (kind == KIND_SHADOW) {
        stop = 1.0 - SHADOW_MIN_TRANSMITTANCE;
    } else {
        float m = max(max(max(weight.x, weight.y), weight.z), 1.17549435e-38);
        stop = clamp(1.0 - sh.misc.x / m, 0.0, 1.0);
    }
    uint64_t k0 = 0ul;
    if (!isinf(box_in)) {
        k0 = uint64_t(max(ceil(box_in / sh.misc.z), 0.0));
    }
    walk[s].at = vec4(o, 0.0);
    walk[s].dir = vec4(d, box_out);
    uint flags = kind | (depth << 8) | (entered ? 1u << 16 : 0u);
    ids[s].a = uvec4(tag, pixel, flags, hit);
    ids[s].b = uvec4(uint(id), uint(id >> 32), uint(k0), uint(k0 >> 32));
    origin_of[s].origin = vec4(o, box_in);
    origin_of[s].ends = vec4(t_end, 0.0, stop, 0.0);
    shade_of[s].color = vec4(0.0);
    shade_of[s].weight = vec4(weight * geo, 0.0);
    shade_of[s].normal = vec4(h.n, 0.0);
    shade_of[s].prev = vec4(uintBitsToFloat(0x7fc00000u));
    place[s] = place_at;
    path_of[s].x = chain;
    chain = s;
}

// kernel::shade: the ray in slot s ends on surface sf: it finishes, and
// spawns (in this order, as the CPU does) shadow rays towards
// shadow-casting lights, a refraction ray (or, on total internal
// reflection, a stronger reflection) and a reflection ray, within the
// depth limit and above the throughput cut-off, as the effects allow.
// One spawn site in a loop over the candidates (lights, then refraction,
// then reflection) keeps the inlined shader small. Returns the chain of
// children.
uint shade_surface(uint s, Surface sf) {
    finish_ray(s, false, true);
    SceneMaterial mat = materials[sf.m];
    vec3 d = walk[s].dir.xyz;
    vec3 n = sf.n;
    uint depth = ray_depth(s);
    uint64_t id = ray_id(s);
    precise vec3 w = shade_of[s].weight.xyz * (1.0 - origin_of[s].ends.y);
    float local = max(1.0 - mat.k.y - mat.k.z, 0.0);
    vec3 diffuse = mat.diffuse.xyz;
    precise vec3 direct = w * local * sh.background.w * diffuse;
    vec3 w_reflect = w * mat.k.y;
    uint lights_n = local > 0.0 ? sh.counts.y : 0u;
    uint chain = NO_CHILD;
    uint64_t k = 0ul;
    for (uint j = 0u; j < lights_n + 2u; j++) {
        if (j == lights_n) {
            if (direct != vec3(0.0)) {
                deposit(ids[s].a.y, vec4(direct, 0.0));
            }
            if (depth >= sh.counts.w) {
                break;
            }
        }
        bool make = false;
        vec3 o, dir, cw;
        uint kind;
        float dist = 0.0;
        float geo = 1.0;
        if (j < lights_n) {
            SceneLight light = lights[j];
            if (light.at.w > 0.5) {
                vec3 e = light.at.xyz - sf.q;
                dist = length(e);
                dir = e / dist;
            } else {
                dir = -normalize(light.at.xyz);
                dist = 1.0 / 0.0;
            }
            float ndl = dot(n, dir);
            if (ndl <= 0.0) {
                continue;
            }
            vec3 hv = dir - d;
            float hl = length(hv);
            hv = hl > 0.0 ? hv / hl : vec3(0.0);
            float spec = mat.diffuse.w * pow(max(dot(n, hv), 0.0), mat.k.x);
            precise vec3 c = w * local * (diffuse * ndl + vec3(spec)) * light.color.xyz;
            if (max(max(c.x, c.y), c.z) <= 0.0) {
                continue;
            }
            if (!(SHADOWS && light.color.w > 0.5)) {
                direct += c;
                continue;
            }
            o = leave_origin(sf.q, n, dir);
            dist = isinf(dist) ? dist : length(sf.q + dir * dist - o);
            geo = transmission(o, dir, dist);
            kind = KIND_SHADOW;
            cw = c;
            make = true;
        } else if (j == lights_n) {
            if (!(REFRACTION && mat.k.z > 0.0)) {
                continue;
            }
            float eta = sf.n1 / sf.n2;
            float cos_i = clamp(-dot(d, n), -1.0, 1.0);
            float sin2_t = eta * eta * (1.0 - cos_i * cos_i);
            if (sin2_t > 1.0) {
                w_reflect += w * mat.k.z; // total internal reflection
                continue;
            }
            cw = w * mat.k.z;
            if (max(max(cw.x, cw.y), cw.z) < sh.misc.x) {
                continue;
            }
            float cos_t = sqrt(1.0 - sin2_t);
            dir = normalize(eta * d + (eta * cos_i - cos_t) * n);
            kind = KIND_REFRACTION;
            make = true;
        } else {
            float wr = max(max(w_reflect.x, w_reflect.y), w_reflect.z);
            if (!(REFLECTION && wr > 0.0 && wr >= sh.misc.x)) {
                continue;
            }
            dir = d - 2.0 * dot(d, n) * n;
            cw = w_reflect;
            kind = KIND_REFLECTION;
            make = true;
        }
        if (make) {
            if (kind != KIND_SHADOW) {
                o = leave_origin(sf.q, n, dir);
            }
            uint child_depth = kind == KIND_SHADOW ? depth : depth + 1u;
            spawn(ids[s].a.x, ids[s].a.y, o, dir, kind, child_depth, child_id(id, k), cw, dist,
                  geo, chain);
            k += 1ul;
        }
    }
    return chain;
}

// kernel::settle after a stretch of marching that took every sample
// before the end (`reached`: the ray's t_end lies within it): at the
// surface it is to be shaded (STEP_SURFACE, sf set); a shadow ray at its
// light, or a ray with no surface, escapes (STEP_DONE). STEP_MOVES when
// the end is not reached.
uint settle_reached(uint s, bool reached, out Surface sf) {
    if (!reached) {
        return STEP_MOVES;
    }
    uint hit = ids[s].a.w;
    if (ray_kind(s) == KIND_SHADOW || hit == NO_HIT) {
        finish_ray(s, true, false);
        return STEP_DONE;
    }
    SceneObject ob = objects[hit];
    vec3 o = origin_of[s].origin.xyz;
    vec3 d = walk[s].dir.xyz;
    precise vec3 q = o + origin_of[s].ends.x * d;
    float ior = materials[ob.info.y].k.w;
    sf.q = q;
    sf.n = shade_of[s].normal.xyz;
    sf.m = ob.info.y;
    sf.n1 = 1.0;
    sf.n2 = 1.0;
    if (ob.info.x >= 2u) {
        bool inside = object_contains(hit, o);
        sf.n1 = inside ? ior : 1.0;
        sf.n2 = inside ? 1.0 : ior;
    }
    return STEP_SURFACE;
}

// kernel::settle at an iso-surface crossing: the normal from the
// volume's gradient, turned to face the ray (none: against the ray), the
// declared material, and the medium changing as the value rises or falls.
Surface iso_surface(uint s, IsoCrossing iso) {
    vec3 o = origin_of[s].origin.xyz;
    vec3 d = walk[s].dir.xyz;
    precise vec3 q = o + iso.t * d;
    cv = iso.vol;
    precise vec3 u = (q - vp.origin.xyz) / vp.spacing.xyz;
    vec3 g = gradient(u);
    float len = length(g);
    Surface sf;
    if (len > 0.0 && !isinf(len) && !isnan(len)) {
        vec3 n = g * (1.0 / len);
        sf.n = dot(n, d) > 0.0 ? -n : n;
    } else {
        sf.n = -d;
    }
    sf.q = q;
    sf.m = uint(span[iso.vol].iso.y);
    float ior = materials[sf.m].k.w;
    sf.n1 = iso.entering ? 1.0 : ior;
    sf.n2 = iso.entering ? ior : 1.0;
    return sf;
}

// kernel::advance in the outside region: a ray that has not been in the
// box and reaches it before its end enters it (STEP_MOVES, `next` its
// first cell); otherwise it settles — its surface, its light, or away.
uint advance_outside(uint s, out uint next, out Surface sf) {
    vec3 o = origin_of[s].origin.xyz;
    vec3 d = walk[s].dir.xyz;
    float t_end = origin_of[s].ends.x;
    bool entered = (ids[s].a.z >> 16 & 1u) != 0u;
    next = OUTSIDE;
    if (!entered && origin_of[s].origin.w < t_end) {
        ids[s].a.z |= 1u << 16;
        float t0, t1;
        vec3 q;
        if (grid_entry(o, d, t0, t1, q)) {
            uint c = grid_place(q, d);
            if (c != OUTSIDE) {
                walk[s].at = vec4(q, t0);
                next = c;
                return STEP_MOVES;
            }
        }
    }
    uint step = settle_reached(s, !isinf(t_end), sf);
    if (step == STEP_MOVES) {
        finish_ray(s, true, false);
        return STEP_DONE;
    }
    return step;
}

#endif
