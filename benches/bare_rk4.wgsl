// The reference the GPU kernel is measured against (benches/bare.rs): a bare RK4 of the same
// closed loop (plant, observer, control law every step, the gut in closed form), f32, with no
// metrics, no box check, no meals and no samples: only the arithmetic of the model.

struct Nom {
    p: vec4<f32>,      // p1, p2, p3, p4
    q: vec4<f32>,      // p5, egp, p6, inv_tmax
    l: vec4<f32>,
    k: vec4<f32>,
    xs: vec4<f32>,
    c: vec4<f32>,      // u_b, u_max, half_dt, dt
    ra: vec4<f32>,     // gut stage 2 and 3 coefficients (d1, d2)
    rb: vec4<f32>,     // gut stage 4 (d1, d2), dt/6, unused
    g: vec4<f32>,      // gut step d1, d2 from d1, d2 from d2, unused
}
@group(0) @binding(0) var<uniform> nom: Nom;
@group(0) @binding(1) var<uniform> run: vec4<u32>;   // lanes, steps, stride
@group(0) @binding(2) var<storage, read> plant: array<f32>;
@group(0) @binding(3) var<storage, read_write> state: array<f32>;

struct S { x1: f32, x2: f32, x3: f32, x4: f32, h1: f32, h2: f32, h3: f32, h4: f32 }
struct P { p1: f32, p2: f32, p3: f32, p4: f32, p5: f32, egp: f32, p6: f32 }

fn rhs(nm: Nom, pp: P, s: S, ra: f32, u: f32, y: f32) -> S {
    let e = s.h1 - y;
    return S(
        fma(-(pp.p1 + s.x2), s.x1, pp.egp + ra),
        fma(pp.p3, s.x3, -(pp.p2 * s.x2)),
        pp.p4 * (s.x4 - s.x3),
        fma(pp.p6, u, -(pp.p5 * s.x4)),
        fma(nm.l.x, e, fma(-nm.p.x, s.h1, fma(-s.h2, y, nm.q.y))),
        fma(nm.l.y, e, fma(nm.p.z, s.h3, -(nm.p.y * s.h2))),
        fma(nm.l.z, e, nm.p.w * (s.h4 - s.h3)),
        fma(nm.l.w, e, fma(nm.q.z, u, -(nm.q.x * s.h4))),
    );
}

fn axpy(a: f32, k: S, s: S) -> S {
    return S(fma(a, k.x1, s.x1), fma(a, k.x2, s.x2), fma(a, k.x3, s.x3), fma(a, k.x4, s.x4),
             fma(a, k.h1, s.h1), fma(a, k.h2, s.h2), fma(a, k.h3, s.h3), fma(a, k.h4, s.h4));
}

@compute @workgroup_size(64)
fn bare_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= run.x {
        return;
    }
    let n = run.z;
    // literal indices only: a dynamically indexed array would live in memory
    let pp = P(plant[i], plant[n + i], plant[2u * n + i], plant[3u * n + i], plant[4u * n + i],
               plant[5u * n + i], plant[6u * n + i]);
    var s = S(state[i], state[n + i], state[2u * n + i], state[3u * n + i],
              state[6u * n + i], state[7u * n + i], state[8u * n + i], state[9u * n + i]);
    let nom = nom;
    let steps = run.y;
    var d1 = state[4u * n + i];
    var d2 = state[5u * n + i];
    for (var t = 0u; t < steps; t++) {
        let du = fma(nom.k.x, s.h1 - nom.xs.x, fma(nom.k.y, s.h2 - nom.xs.y,
                 fma(nom.k.z, s.h3 - nom.xs.z, nom.k.w * (s.h4 - nom.xs.w))));
        let u = min(max(nom.c.x + du, 0.0), nom.c.y);
        let y = s.x1;
        let k1 = rhs(nom, pp, s, d2 * nom.q.w, u, y);
        let k2 = rhs(nom, pp, axpy(nom.c.z, k1, s), fma(nom.ra.x, d1, nom.ra.y * d2), u, y);
        var sum = axpy(2.0, k2, k1);
        let k3 = rhs(nom, pp, axpy(nom.c.z, k2, s), fma(nom.ra.z, d1, nom.ra.w * d2), u, y);
        sum = axpy(2.0, k3, sum);
        let k4 = rhs(nom, pp, axpy(nom.c.w, k3, s), fma(nom.rb.x, d1, nom.rb.y * d2), u, y);
        sum = axpy(1.0, k4, sum);
        s = axpy(nom.rb.z, sum, s);
        let nd2 = fma(nom.g.y, d1, nom.g.z * d2);
        d1 = nom.g.x * d1;
        d2 = nd2;
    }
    state[i] = s.x1;
    state[n + i] = s.x2;
    state[2u * n + i] = s.x3;
    state[3u * n + i] = s.x4;
    state[4u * n + i] = d1;
    state[5u * n + i] = d2;
    state[6u * n + i] = s.h1;
    state[7u * n + i] = s.h2;
    state[8u * n + i] = s.h3;
    state[9u * n + i] = s.h4;
}
