//! The design-based valve models — loaded solve, material, open state, bicuspid fusion,
//! layers. Each test names the invariant it protects and why its tolerance is what it is.
//!
//! Run: `cargo test --no-default-features --test valve_construction -- --nocapture`
//! (prints the numbers docs/valve.md quotes).

use cusp::structure::{Family, Structure};
use cusp::valve::loaded::solve_loaded;
use cusp::valve::reference::Material;
use cusp::valve::skeleton::Lattice;
use cusp::valve::*;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn rot(p: [f64; 3], th: f64) -> [f64; 3] {
    let (s, c) = th.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]
}

/// The loaded solve converges below the documented tolerance (1e-3 dyn) at three resolutions, and
/// the geometry converges: nodes at the same (u, v) of the N and 2N lattices approach each other.
#[test]
fn loaded_solve_converges_and_geometry_converges_with_resolution() {
    let mut sols = Vec::new();
    for n in [48, 96, 192] {
        let spec = ValveSpec::new(Variant::Tricuspid, n);
        let lat = spec.validate().unwrap();
        let l = solve_loaded(&lat, &spec).unwrap();
        println!(
            "N = {n}: loaded ‖F‖₂ = {:.3e} dyn after {} Newton steps ({} unknowns)",
            l.stats.residual, l.stats.iterations, l.stats.unknowns
        );
        assert!(l.stats.residual < spec.tol, "N = {n}: ‖F‖ = {}", l.stats.residual);
        assert!(l.x.iter().flatten().all(|v| v.is_finite()));
        sols.push((lat, l.x));
    }
    // max distance between coincident parameter points: coarse (j, k) = fine (2j, 2k)
    let diff = |c: &(Lattice, Vec<[f64; 3]>), f: &(Lattice, Vec<[f64; 3]>)| -> f64 {
        let mut e: f64 = 0.0;
        for k in 0..c.0.kmax {
            for j in 0..c.0.n {
                e = e.max(dist(c.1[c.0.idx(j, k)], f.1[f.0.idx(2 * j, 2 * k)]));
            }
        }
        e
    };
    let e1 = diff(&sols[0], &sols[1]);
    let e2 = diff(&sols[1], &sols[2]);
    let order = (e1 / e2).log2();
    println!("max |X_N − X_2N|: N = 48→96 {e1:.4e} cm, 96→192 {e2:.4e} cm, observed order {order:.2}");
    // The scheme is first order at the one-sided free edge, so we require at least order 0.8
    // (a non-converging discretisation gives ≈ 0; a second-order one ≈ 2).
    assert!(order > 0.8, "observed order {order:.2}");
    // and the geometry is already sub-structure-spacing at N = 96 → 192 (ds(96) = 0.082 cm)
    assert!(e2 < 0.5 * Lattice::new(96).unwrap().ds(), "e = {e2}");
}

/// Every link's loaded tension equals κ(e^{λε*} − 1) at its prescribed strain; the rest length
/// gives exactly that strain. Both are algebraic identities, so round-off is the only error:
/// 1e-12 relative (a few ulps through exp and a division).
#[test]
fn every_link_reproduces_its_loaded_tension() {
    let spec = ValveSpec::new(Variant::Tricuspid, 48);
    let lat = spec.validate().unwrap();
    let l = solve_loaded(&lat, &spec).unwrap();
    let mat = Material::from_loaded(&lat, &spec, &l.x, &l.tension);
    assert_eq!(mat.links.len(), l.tension.len());
    for (r, &t) in mat.links.iter().zip(l.tension.iter()) {
        let len = dist(l.x[r.a], l.x[r.b]);
        let e = len / r.rest - 1.0;
        let eps = if r.family == Family::Circumferential { 0.15 } else { 0.54 };
        assert!((e - eps).abs() < 1e-12, "strain {e} ≠ {eps}");
        assert!(t > 0.0);
        assert!((r.force(len) - t).abs() <= 1e-12 * t, "F = {} vs t = {t}", r.force(len));
        assert!((r.kappa * ((r.rate * eps).exp() - 1.0) - t).abs() <= 1e-12 * t);
    }
}

/// Tangent moduli dσ/dE = κλe^{λε*}/(w·h) at the loaded strains (definition in
/// src/valve/reference.rs), against the design paper's reported values (order of magnitude:
/// |log₁₀(ours/paper)| < 0.5, i.e. within a factor √10 ≈ 3.2).
#[test]
fn tangent_moduli_agree_with_the_paper_in_order_of_magnitude() {
    let spec = ValveSpec::new(Variant::Tricuspid, 96);
    let lat = spec.validate().unwrap();
    let l = solve_loaded(&lat, &spec).unwrap();
    let mat = Material::from_loaded(&lat, &spec, &l.x, &l.tension);
    let c = mat.modulus_stats(&lat, &l.x, 0.044, Family::Circumferential);
    let r = mat.modulus_stats(&lat, &l.x, 0.044, Family::Radial);
    println!("N = 96 tangent moduli (dyn/cm²)      min        mean       max        belly");
    println!("  circumferential ours       {:.3e}  {:.3e}  {:.3e}  {:.3e}", c.min, c.mean, c.max, c.belly);
    println!("  circumferential paper      6.6e7      1.4e8      1.7e9      9.4e7");
    println!("  radial ours                {:.3e}  {:.3e}  {:.3e}  {:.3e}", r.min, r.mean, r.max, r.belly);
    println!("  radial paper               2.4e5      5.7e6      3.2e7      8.5e6");
    // profile along the centre column of leaflet 0, annulus → free edge
    let moduli = mat.tangent_moduli(&lat, &l.x, 0.044);
    let jb = lat.n_each / 2;
    let mut prof = String::new();
    for (r, e) in mat.links.iter().zip(moduli.iter()) {
        let (j, k) = lat.jk(r.a);
        if j == jb && r.family == Family::Radial && k % 2 == 0 {
            prof += &format!(" k={k}: {e:.2e}");
        }
    }
    println!("  radial modulus along the centre column:{prof}");
    let close = |ours: f64, paper: f64| (ours / paper).log10().abs() < 0.5;
    for (name, ours, paper) in [
        ("circ min", c.min, 6.6e7),
        ("circ mean", c.mean, 1.4e8),
        ("circ max", c.max, 1.7e9),
        ("circ belly", c.belly, 9.4e7),
        ("rad min", r.min, 2.4e5),
        ("rad mean", r.mean, 5.7e6),
        ("rad max", r.max, 3.2e7),
        ("rad belly", r.belly, 8.5e6),
    ] {
        assert!(close(ours, paper), "{name}: ours {ours:.3e}, paper {paper:.3e}");
    }
    // circumferential is the stiff direction, by about an order of magnitude at the belly
    assert!(c.belly > 5.0 * r.belly);
}

/// Signed distance by which leaflet m's free edge stops short of the valve axis (measured
/// toward its own cusp centre): ≤ 0 means the free edge reaches or crosses the axis.
fn centre_gap(lat: &Lattice, x: &[[f64; 3]], m: usize) -> f64 {
    let p = x[lat.idx(m * lat.n_each + lat.n_each / 2, lat.kmax - 1)];
    let th = (2.0 * m as f64 + 1.0) * std::f64::consts::PI / 3.0;
    p[0] * th.cos() + p[1] * th.sin()
}

/// The closed tricuspid valve coapts: every leaflet's free-edge midpoint reaches the axis, and
/// every free-edge node of the half next to a commissure reaches that commissure's plane.
/// Tolerance 0: the leaflets have no contact in the loaded equations, so coaptation shows as
/// the free edges crossing (overlap), reported as the negative "gap".
#[test]
fn closed_tricuspid_coapts() {
    let spec = ValveSpec::new(Variant::Tricuspid, 96);
    let lat = spec.validate().unwrap();
    let l = solve_loaded(&lat, &spec).unwrap();
    let kf = lat.kmax - 1;
    for m in 0..3 {
        let g = centre_gap(&lat, &l.x, m);
        println!("leaflet {m}: free-edge midpoint {g:.4} cm from the axis toward its cusp (negative: crosses)");
        assert!(g <= 0.0, "leaflet {m} stops {g} cm short of the axis");
        // half next to commissure m (θ = 2πm/3): signed distance to its plane, + toward leaflet m
        let th = std::f64::consts::TAU * m as f64 / 3.0;
        let e_th = [-th.sin(), th.cos(), 0.0];
        let mut worst = f64::NEG_INFINITY;
        for jl in 1..=lat.n_each / 2 {
            let p = l.x[lat.idx(m * lat.n_each + jl, kf)];
            worst = worst.max(p[0] * e_th[0] + p[1] * e_th[1]);
        }
        println!("  free-edge half at commissure {m}: largest distance from its plane on its own side {worst:.4} cm");
        assert!(worst <= 0.0, "gap at commissure {m}: {worst}");
    }
    // the open configuration is open: each free-edge midpoint lies well away from the axis
    let v = build(&spec).unwrap();
    for m in 0..3 {
        let g = centre_gap(&lat, &v.initial, m);
        println!("open: leaflet {m} free-edge midpoint {g:.4} cm from the axis");
        assert!(g > 0.4 * skeleton::RADIUS, "open leaflet {m}: {g}");
    }
}

/// Bicuspid: fused free-edge pairs coincide bit for bit; the material and reference state are
/// the tricuspid valve's exactly; the three variants are one construction rotated by 2πc/3 with
/// the columns shifted by c·N/3. Positions agree to 1e-10 cm: each leaflet is solved on its
/// own with the same arithmetic, so the construction is rotation-equivariant up to the round-off
/// of cos/sin in the boundary positions (~1e-16 cm), amplified by Newton (measured 2e-15 cm).
#[test]
fn bicuspid_variants_fuse_exactly_and_share_the_material() {
    let n = 48;
    let tri = build(&ValveSpec::new(Variant::Tricuspid, n)).unwrap();
    let lat = tri.lattice;
    let mut built = Vec::new();
    for v in [Variant::FusedLcRc, Variant::FusedNcLc, Variant::FusedRcNc] {
        let b = build(&ValveSpec::new(v, n)).unwrap();
        assert_eq!(b.material, tri.material, "{v}: material differs from the tricuspid valve");
        assert_eq!(b.loaded, tri.loaded);
        assert_eq!(b.fused_pairs.len(), lat.n_each / 2, "{v}");
        for &(a, c) in &b.fused_pairs {
            assert_eq!(b.initial[a], b.initial[c], "{v}: fused pair ({a}, {c}) not identical");
            assert_ne!(a, c);
        }
        // the fused pairs straddle the right commissure
        let cm = v.fused_commissure().unwrap();
        let jc = cm * lat.n_each;
        for &(a, c) in &b.fused_pairs {
            let (ja, _) = lat.jk(a);
            let (jb, _) = lat.jk(c);
            let off = |j: usize| ((j + lat.n - jc) % lat.n).min((jc + lat.n - j) % lat.n);
            assert_eq!(off(ja), off(jb));
            assert!(off(ja) <= lat.n_each / 2);
        }
        built.push(b);
    }
    let mut worst: f64 = 0.0;
    for (c, b) in built.iter().enumerate().skip(1) {
        let th = std::f64::consts::TAU * c as f64 / 3.0;
        for k in 0..lat.kmax {
            for j in 0..lat.n {
                let p0 = built[0].initial[lat.idx(j, k)];
                let pc = b.initial[lat.idx((j + c * lat.n_each) % lat.n, k)];
                worst = worst.max(dist(rot(p0, th), pc));
            }
        }
    }
    println!("variants as rotations of LC/RC fusion: max deviation {worst:.3e} cm");
    assert!(worst < 1e-10, "variants differ by more than a rotation: {worst}");
    // and a fused valve is not the tricuspid one
    let moved = (0..lat.nodes()).map(|i| dist(built[0].initial[i], tri.initial[i])).fold(0.0, f64::max);
    assert!(moved > 0.1, "fusion changed nothing ({moved})");
}

/// End to end: the open tricuspid valve, loaded with 60 mmHg through the exponential law and
/// its designed material, closes exactly onto the designed loaded configuration (the material
/// makes that shape an equilibrium; Newton finds it again from the open state). Tolerance
/// 1e-9 cm: both are Newton solutions to ‖F‖₂ < 1e-3 dyn of the same equations (measured
/// 3e-16 cm). The bicuspid valves close too, their fused pairs staying one point.
#[test]
fn open_valve_under_load_closes_onto_the_design() {
    let tri = build(&ValveSpec::new(Variant::Tricuspid, 48)).unwrap();
    let (x, s) = fusion::solve_closed(&tri).unwrap();
    let d = x.iter().zip(tri.loaded.iter()).map(|(a, b)| dist(*a, *b)).fold(0.0, f64::max);
    println!(
        "tricuspid: closed from open in {} Newton steps ({} continuation steps), max |X − X_loaded| = {d:.3e} cm",
        s.iterations, s.continuation_steps
    );
    assert!(s.residual < tri.spec.tol);
    assert!(d < 1e-9, "closed ≠ design: {d}");
    let b = build(&ValveSpec::new(Variant::FusedRcNc, 48)).unwrap();
    let (x, s) = fusion::solve_closed(&b).unwrap();
    assert!(s.residual < b.spec.tol);
    for &(p, q) in &b.fused_pairs {
        assert_eq!(x[p], x[q]);
    }
    // the fused valve closes differently from the tricuspid one
    let d = x.iter().zip(tri.loaded.iter()).map(|(a, b)| dist(*a, *b)).fold(0.0, f64::max);
    println!("fused RC/NC: closed in {} Newton steps, differs from the tricuspid closed state by up to {d:.3} cm", s.iterations);
    assert!(d > 0.05);
}

/// Three layers 0.022 cm apart, κ split over the layers, targets and cross springs as in the authors' export;
/// links of 2·ds or longer split into pieces that each keep the original strain (so the chain
/// carries the original force); the scaffold is all targets.
#[test]
fn layers_targets_and_scaffold() {
    for v in [Variant::Tricuspid, Variant::FusedLcRc] {
        let valve = build(&ValveSpec::new(v, 48)).unwrap();
        let lat = valve.lattice;
        let s: Structure = (&valve).try_into().unwrap();
        println!("{s}");
        let np = lat.nodes();
        assert!(s.points.len() > 3 * np, "no link was split");
        assert!(s.links.len() > 3 * valve.material.links.len());
        assert_eq!(s.springs.len(), 2 * np);
        for sp in &s.springs {
            // layers are offsets along a unit normal: exact spacing up to round-off (1e-12 cm)
            let d = dist(s.points[sp.a as usize], s.points[sp.b as usize]);
            assert!((d - 0.022).abs() < 1e-12, "layer spacing {d}");
            assert!((sp.stiffness - 1e4 / 65536.0 * valve.spec.load_pressure / 0.00477 / 3.0).abs() < 1e-6);
        }
        // unsplit links come first, layer by layer, in material order
        let unsplit: Vec<_> =
            valve.material.links.iter().filter(|r| dist(valve.initial[r.a], valve.initial[r.b]) < 2.0 * lat.ds()).collect();
        for (l, r) in s.links.iter().zip(unsplit.iter().cycle()).take(unsplit.len()) {
            assert_eq!((l.a as usize, l.b as usize), (r.a, r.b));
            assert_eq!(l.kappa, r.kappa / 3.0);
            assert_eq!(l.rest_length, r.rest);
        }
        // every piece of a split link keeps the strain of its parent: E = L/R − 1 is the same
        // for all pieces of a chain; check it against the parent via the layer-0 chains
        let split: Vec<_> =
            valve.material.links.iter().filter(|r| dist(valve.initial[r.a], valve.initial[r.b]) >= 2.0 * lat.ds()).collect();
        let pieces: Vec<_> = s.links.iter().filter(|l| l.a as usize >= 3 * np || l.b as usize >= 3 * np).collect();
        assert!(!split.is_empty() && !pieces.is_empty());
        let mut chain_start = 0;
        for r in split.iter() {
            let e = dist(valve.initial[r.a], valve.initial[r.b]) / r.rest - 1.0;
            let pcount = (dist(valve.initial[r.a], valve.initial[r.b]) / lat.ds()).floor() as usize;
            for pc in &pieces[chain_start..chain_start + pcount] {
                let ep = dist(s.points[pc.a as usize], s.points[pc.b as usize]) / pc.rest_length - 1.0;
                // same strain to round-off (1e-12: a few ulps in lengths and a division)
                assert!((ep - e).abs() < 1e-12, "piece strain {ep} vs parent {e}");
                assert_eq!(pc.kappa, r.kappa / 3.0);
            }
            chain_start += pcount;
        }
        let boundary = (0..lat.nodes()).filter(|&i| {
            let (j, k) = lat.jk(i);
            lat.is_boundary(j, k)
        });
        let nb = boundary.count();
        let next = 6 * (lat.kmax - 1);
        assert_eq!(s.targets.len(), 3 * nb + 2 * next);
        let kt = (8.0 / 48.0) * (192.0 / 48.0) * valve.spec.load_pressure / 0.00477 / 3.0;
        assert!(s.targets.iter().all(|t| (t.stiffness - kt).abs() < 1e-9 * kt && t.position == s.points[t.point as usize]));
        // after splitting no link is 2·ds or longer (pieces are L/⌊L/ds⌋ < 1.5·ds)
        let ds = lat.ds();
        let longest = s.links.iter().map(|l| dist(s.points[l.a as usize], s.points[l.b as usize])).fold(0.0, f64::max);
        println!("  {} links split; longest link {longest:.4} cm, 2·ds = {:.4} cm", split.len(), 2.0 * ds);
        assert!(longest < 2.0 * ds);
        // the first layer is the membrane itself; the others lie on the ventricular side (−n̂)
        assert_eq!(&s.points[..np], &valve.initial[..]);
        // the other layers lie on the ventricular side: X_u × X_v points to the aorta, so the
        // layer-1 offset has a negative component along it (checked at the belly)
        let nrm = layers::normals(&lat, &valve.initial, v.fused_commissure()).unwrap();
        let ib = lat.idx(lat.n_each + lat.n_each / 2, lat.kmax / 2);
        let off: Vec<f64> = (0..3).map(|d| s.points[np + ib][d] - s.points[ib][d]).collect();
        assert!((off[0] * nrm[ib][0] + off[1] * nrm[ib][1] + off[2] * nrm[ib][2] + 0.022).abs() < 1e-12);
    }
    let valve = build(&ValveSpec::new(Variant::Tricuspid, 48)).unwrap();
    let sc = valve.scaffold();
    println!("{sc}");
    assert_eq!(sc.targets.len(), sc.points.len());
    assert!(sc.points.iter().all(|p| p[2] >= 0.0 && p[2] <= 1.75 + 1e-12));
    let r_min = sc.points.iter().map(|p| p[0].hypot(p[1])).fold(f64::INFINITY, f64::min);
    assert!((r_min - skeleton::RADIUS).abs() < 1e-12);
}

/// Bad parameters give an error that names the parameter and what would be valid.
#[test]
fn bad_parameters_are_clear_errors() {
    let e = build(&ValveSpec::new(Variant::Tricuspid, 100)).unwrap_err().to_string();
    assert!(e.contains("N = 100") && e.contains("96") && e.contains("192"), "{e}");
    let mut s = ValveSpec::new(Variant::FusedLcRc, 48);
    s.load_pressure = -5.0;
    let e = build(&s).unwrap_err().to_string();
    assert!(e.contains("load_pressure") && e.contains("-5"), "{e}");
    s.load_pressure = f64::NAN;
    assert!(build(&s).unwrap_err().to_string().contains("load_pressure"));
    let mut s = ValveSpec::new(Variant::Tricuspid, 48);
    s.strain_rad = 0.0;
    assert!(build(&s).unwrap_err().to_string().contains("strain_rad"));
    let mut s = ValveSpec::new(Variant::Tricuspid, 48);
    s.layers = 0;
    assert!(build(&s).unwrap_err().to_string().contains("layers"));
    let e = ValveBuilder::new(Variant::Tricuspid).dx(-0.1).build().unwrap_err().to_string();
    assert!(e.contains("dx"), "{e}");
    for b in [-1.0, f64::NAN, f64::INFINITY] {
        let mut s = ValveSpec::new(Variant::Tricuspid, 48);
        s.bending = b;
        let e = build(&s).unwrap_err().to_string();
        assert!(e.contains("bending") && e.contains("≥ 0 dyn/cm"), "{e}");
    }
    // strict spec files: an unknown key is rejected, and the error lists the valid keys
    let e = toml::from_str::<ValveSpec>("variant = \"fused_lc_rc\"\nnn = 48\n").unwrap_err().to_string();
    assert!(e.contains("nn") && e.contains("load_pressure"), "{e}");
    let ok: ValveSpec = toml::from_str("variant = \"fused_rc_nc\"\nn = 96\n").unwrap();
    assert_eq!((ok.variant, ok.n), (Variant::FusedRcNc, 96));
    // into the crate error
    let ce: cusp::Error = build(&ValveSpec::new(Variant::Tricuspid, 7)).unwrap_err().into();
    assert!(ce.to_string().starts_with("valve:"));
}

/// VTK polydata of a valve: header, point and polygon counts consistent.
#[test]
fn vtk_polydata_is_consistent() {
    let v = build(&ValveSpec::new(Variant::FusedNcLc, 24)).unwrap();
    let dir = lpn::scratch::ScratchDir::new("valve-vtk");
    let path = dir.join("v.vtk");
    pictures::write_vtk(&path, &v.lattice, &v.initial, "fused NC/LC").unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "# vtk DataFile Version 3.0");
    let np = v.lattice.nodes();
    assert_eq!(lines[4], format!("POINTS {np} double"));
    let nq = v.lattice.n * (v.lattice.kmax - 1);
    assert_eq!(lines[5 + np], format!("POLYGONS {nq} {}", 5 * nq));
}

/// The leaflet layers may not create a fibre strain the mid-surface design does not have. The
/// bicuspid constructions fold where the fused edge meets the axis and at the unfused
/// commissures; offset along the jumping normals, the outer layer's free-edge fibres there
/// started at 22 % (N = 96) and 63 % (N = 192) strain against at most 15 % on the mid-surface,
/// and the largest fibre stiffness dT/dℓ = κλ/R·e^{λε} was 12× (N = 96) and 2·10¹¹× (N = 192)
/// the tricuspid valve's: no usable Δt at Δx = 0.1 cm. With the cap (valve::layers), every
/// variant's largest fibre stiffness equals the tricuspid valve's to 1 %, no outer-layer link
/// exceeds its family's largest mid-surface strain (to 1e-12), and the tricuspid valve itself
/// changes by less than 10⁻³ of a rest length (the paper's model, kept).
#[test]
fn layers_add_no_strain_beyond_the_mid_surface_design() {
    for n in [96, 192] {
        let mut tri_stiff = f64::NAN;
        for v in [Variant::Tricuspid, Variant::FusedLcRc, Variant::FusedRcNc, Variant::FusedNcLc] {
            let valve = build(&ValveSpec::new(v, n)).unwrap();
            let (s, relaxed) = valve.structure_counted().unwrap();
            let len = |l: &cusp::structure::Link| dist(s.points[l.a as usize], s.points[l.b as usize]);
            let stiff = s.links.iter().map(|l| l.kappa * l.rate / l.rest_length * (l.rate * (len(l) / l.rest_length - 1.0).max(0.0)).exp()).fold(0.0, f64::max);
            // the mid-surface strains by family, from the material and the one-layer initial state
            let mut cap = [f64::NEG_INFINITY; 2];
            for r in &valve.material.links {
                let f = usize::from(r.family == Family::Radial);
                cap[f] = cap[f].max(dist(valve.initial[r.a], valve.initial[r.b]) / r.rest - 1.0);
            }
            let worst = s.links.iter().map(|l| len(l) / l.rest_length - 1.0 - cap[usize::from(l.family == Family::Radial)]).fold(f64::NEG_INFINITY, f64::max);
            println!("{v} N = {n}: largest fibre stiffness {stiff:.3e} dyn/cm; {} outer-layer links capped (rest up to {:.2e} longer); largest strain above the family's mid-surface maximum {worst:.1e}", relaxed.links, relaxed.max_lengthening);
            assert!(worst <= 1e-12, "{v} N = {n}: a link starts {worst:e} above its family's mid-surface strain");
            if v == Variant::Tricuspid {
                tri_stiff = stiff;
                assert!(relaxed.max_lengthening < 1e-3, "the tricuspid valve changed by {}", relaxed.max_lengthening);
            } else {
                assert!(stiff <= 1.01 * tri_stiff, "{v} N = {n}: largest fibre stiffness {stiff:e} against the tricuspid valve's {tri_stiff:e}");
            }
        }
    }
}

/// `bending` > 0 puts a bend on every interior point of each fibre line, in every layer, at
/// rest in the built configuration (no force at t = 0, to round-off), with k_b = B(192/N)/layers;
/// and it resists what the tension-only fibres do not: a fibre line folded back on itself at
/// the belly stores no fibre energy in compression, but bending energy.
#[test]
fn leaflet_bends_follow_the_fibre_lines_and_start_at_rest() {
    use cusp::structure::ForceModel;
    let mut spec = ValveSpec::new(Variant::Tricuspid, 48);
    spec.bending = 1.0e4;
    let valve = build(&spec).unwrap();
    let lat = valve.lattice;
    let s: Structure = (&valve).try_into().unwrap();
    let plain: Structure = (&build(&ValveSpec::new(Variant::Tricuspid, 48)).unwrap()).try_into().unwrap();
    assert!(plain.bends.is_empty(), "bending 0 (the default) adds no bends");
    assert_eq!((s.points.len(), s.links.len(), s.springs.len(), s.targets.len()), (plain.points.len(), plain.links.len(), plain.springs.len(), plain.targets.len()));
    let kb = 1.0e4 * (192.0 / 48.0) / 3.0;
    assert!(s.bends.iter().all(|b| (b.stiffness - kb).abs() < 1e-12 * kb));
    // Every bend's ends are fibre neighbours of its middle, of one family, on opposite sides.
    let fam_of = |p: u32, q: u32| s.links.iter().find(|l| (l.a, l.b) == (p, q) || (l.a, l.b) == (q, p)).map(|l| l.family);
    for b in &s.bends {
        let (fa, fc) = (fam_of(b.a, b.b), fam_of(b.c, b.b));
        assert!(fa.is_some() && fa == fc, "bend {b:?}: its ends are not fibre neighbours of one family");
    }
    // Counts: per layer, one circumferential bend per point of every row with two neighbours
    // along it, and one radial bend per interior point of each radial chain (lattice and split
    // points): each layer has the same number, and the free edge row and the belly have them.
    let per_layer = s.bends.len() / 3;
    assert_eq!(s.bends.len(), 3 * per_layer);
    let np = lat.nodes();
    let layer_of = |p: u32| if (p as usize) < 3 * np { p as usize / np } else { usize::MAX };
    for c in 0..3 {
        let n = s.bends.iter().filter(|b| layer_of(b.b) == c).count();
        assert!(n > np, "layer {c}: {n} bends at lattice points, fewer than its {np} points");
    }
    // At rest in the built configuration: the forces with and without bends agree to round-off.
    let (m, m0) = (ForceModel::new(std::slice::from_ref(&s)).unwrap(), ForceModel::new(std::slice::from_ref(&plain)).unwrap());
    let (mut f, mut f0) = (vec![[0.0; 3]; s.points.len()], vec![[0.0; 3]; s.points.len()]);
    m.forces(&s.points, &mut Default::default(), &mut f).unwrap();
    m0.forces(&s.points, &mut Default::default(), &mut f0).unwrap();
    let scale = f0.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    let diff = f.iter().flatten().zip(f0.iter().flatten()).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
    // D − D₀ = 0 up to the rounding of X_a − 2X_b + X_c (~1e-16 cm): k_b·1e-15 ≪ 1e-9 of the forces
    assert!(diff <= 1e-9 * scale, "bending force at rest {diff:e} dyn (fibre forces up to {scale:e})");
    // Collapse a point near the free edge onto the row below (a collapsed row, as a coarse grid
    // lets happen): the radial link between them is compressed and stores nothing, the bends
    // on the point's lines store ½k_b|ΔD|² each.
    let only = Structure { name: "bends".into(), points: s.points.clone(), bends: s.bends.clone(), ..Default::default() };
    let mb = ForceModel::new(std::slice::from_ref(&only)).unwrap();
    assert!(mb.energy(&s.points).unwrap() < 1e-20, "bending energy at rest");
    let mut x = s.points.clone();
    let (j, k) = (lat.n_each / 2, lat.kmax - 2);
    let (i, below) = (lat.idx(j, k), lat.idx(j, k - 1));
    let link = s.links.iter().find(|l| (l.a as usize, l.b as usize) == (i, below) || (l.a as usize, l.b as usize) == (below, i));
    if let Some(l) = link {
        assert_eq!(cusp::structure::forces::link_tension(l, 0.0).0, 0.0, "a collapsed link carries no tension");
    }
    let delta = [0, 1, 2].map(|d| x[below][d] - x[i][d]);
    x[i] = x[below];
    let mut expect = 0.0;
    for b in &s.bends {
        let c = [(b.a, 1.0), (b.b, -2.0), (b.c, 1.0)].iter().find(|(p, _)| *p as usize == i).map_or(0.0, |(_, c)| *c);
        expect += 0.5 * b.stiffness * c * c * (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]);
    }
    let w = mb.energy(&x).unwrap();
    println!("collapsing one point onto the row below: bending energy {w:.4e} erg (expected {expect:.4e})");
    assert!(expect > 0.0 && (w - expect).abs() < 1e-9 * expect, "bending energy {w:e}, expected {expect:e}");
}
