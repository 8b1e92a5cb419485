//! Fuzzing every input a user hands cusp: scene files, study files, lpn model files, svZeroD JSON
//! and MCAP recordings. Each is mutated from the shipped examples — bytes flipped, cut, repeated,
//! numbers replaced by extremes (0, −1, ±1e308, NaN, ±inf, 2⁶³, 2⁶⁴…), strings emptied — and fed
//! to the same entry points the commands use (parse, check, the consistency checks, the memory
//! budget, a few steps of the model). Every input must end in Ok or in an error: a panic fails
//! the test with the input saved, and the process runs under a 6 GB address-space limit, so an
//! unchecked huge allocation fails it too (the budget checks read that limit and refuse first).
//!
//! The inputs that once broke an entry point are kept in tests/fuzz/<target>/ and replayed first.
//! The default run spends about 25 s in all and prints how many inputs it tried, per target, to
//! stderr (shown without `--nocapture`); `CUSP_FUZZ_SECONDS=3600` soaks for an hour,
//! `CUSP_FUZZ_SEED=n` starts elsewhere. Failures go to target/fuzz-failures/.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// SplitMix64: small, fast, and the same sequence everywhere.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const EXTREMES: &[&str] = &[
    "0", "-1", "1", "0.0", "-0.0", "1e308", "-1e308", "1e-320", "nan", "inf", "-inf", "9223372036854775807", "18446744073709551616", "1e15", "-1e15", "3", "0.5", "1e-9", "2147483648", "\"\"", "\"x\"", "[]", "{}", "true",
];

/// Spans of `text` that look like numbers (digits, sign, point, exponent).
fn numbers(text: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let start_ok = i == 0 || !(text[i - 1].is_ascii_alphanumeric() || text[i - 1] == b'_');
        if start_ok && (text[i].is_ascii_digit() || (text[i] == b'-' && text.get(i + 1).is_some_and(u8::is_ascii_digit))) {
            let s = i;
            i += 1;
            while i < text.len() && (text[i].is_ascii_digit() || b".eE+-_".contains(&text[i])) {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(3) {
        match rng.below(8) {
            // Replace a number by an extreme (most mutations: they reach the checks).
            0..=3 => {
                let spans = numbers(&v);
                if let Some(&(a, b)) = spans.get(rng.below(spans.len())) {
                    let x = EXTREMES[rng.below(EXTREMES.len())].as_bytes();
                    v.splice(a..b, x.iter().copied());
                }
            }
            4 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            5 if !v.is_empty() => {
                let a = rng.below(v.len());
                let b = (a + 1 + rng.below(64)).min(v.len());
                v.drain(a..b);
            }
            6 if !v.is_empty() => {
                let a = rng.below(v.len());
                let b = (a + 1 + rng.below(256)).min(v.len());
                let chunk: Vec<u8> = v[a..b].to_vec();
                let at = rng.below(v.len());
                v.splice(at..at, chunk);
            }
            _ => {
                let n = rng.below(v.len().max(1));
                v.truncate(n);
            }
        }
    }
    v
}

/// One input kind: its examples and what the commands do with it.
struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    run: fn(&[u8]),
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn scene_input(b: &[u8]) {
    use cusp::scene::fsi::Scene3d;
    use cusp::scene::Scene;
    let dir = repo().join("scenes");
    let Ok(s) = Scene::parse_with(&text(b), "fuzz.toml", &dir, &[]) else { return };
    let budget = |s: &dyn Fn() -> Option<cusp::scene::budget::Budget>| {
        if let Some(b) = s() {
            let _ = b.check("fuzz.toml");
            let _ = b.to_string();
        }
    };
    match &s {
        Scene::Aorta(a) => {
            let _ = cusp::scene::consistency::check_3d(a.as_ref(), None);
            budget(&|| a.dx(None).ok().and_then(|dx| a.budget(dx).ok()))
        }
        Scene::Tube(t) => {
            let _ = cusp::scene::consistency::check_3d(t.as_ref(), None);
            budget(&|| t.dx(None).ok().and_then(|dx| t.budget(dx).ok()))
        }
        Scene::ZeroD(z) => {
            if let Ok(mut c) = z.circulation() {
                let _ = cusp::scene::consistency::check_zero_d(z, &c);
                let _ = cusp::scene::stability::check_zero_d_dt(z, &c);
                let _ = lpn::Circulation::initialize(&mut c, 0);
            }
        }
    }
}

fn study_input(b: &[u8]) {
    let dir = repo().join("studies");
    let _ = cusp::study::Study::parse(&text(b), Path::new("fuzz.toml"), &dir, Some(Path::new("/nonexistent-runs")));
}

fn model_input(b: &[u8]) {
    use lpn::Circulation as _;
    let Ok(mut m) = lpn::model::Model::from_toml_str(&text(b), "fuzz.toml", &repo().join("lpn/models")) else { return };
    // The checks `cusp lpn run --dt` and the scenes make against the model's time features.
    for dt in [1e-9, 1e-3, 1.0, 1e300] {
        let _ = cusp::scene::consistency::step_against_features("--dt", dt, "fuzz.toml", &m.time_features());
    }
    let Ok(p) = m.initialize(0) else { return };
    let flows = vec![100.0; p.len()];
    for n in 0..20 {
        match m.advance(n * 100_000, 100_000, &flows) {
            Ok(p) => assert!(p.iter().all(|x| x.is_finite()), "a model step returned {p:?} without an error"),
            Err(_) => return,
        }
    }
}

fn svzerod_input(b: &[u8]) {
    let Ok(m) = lpn::svzerod::Model::from_json(&text(b)) else { return };
    let mut budget = 20_000u64;
    let _ = m.run_with(&mut |step, _| {
        budget = budget.saturating_sub(1);
        step < 20_000
    });
}

fn mcap_input(b: &[u8]) {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let p = std::env::temp_dir().join(format!("cusp-fuzz-{}-{}.mcap", std::process::id(), N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
    std::fs::write(&p, b).unwrap();
    let _ = cusp::coupling::read_recording(&p);
    let _ = std::fs::remove_file(&p);
}

fn files(dir: &str, ext: &str) -> Vec<Vec<u8>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo().join(dir)).unwrap().flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == ext)).collect();
    v.sort();
    v.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

fn targets() -> Vec<Target> {
    vec![
        Target { name: "scene", seeds: files("scenes", "toml"), run: scene_input },
        Target { name: "study", seeds: files("studies", "toml"), run: study_input },
        Target { name: "model", seeds: files("lpn/models", "toml"), run: model_input },
        Target { name: "svzerod", seeds: files("lpn/tests/svzerod_models", "json"), run: svzerod_input },
        Target { name: "mcap", seeds: files("recordings", "mcap"), run: mcap_input },
    ]
}

/// Limit this process's address space: an allocation no check refused fails instead of
/// taking the machine.
fn limit_memory(bytes: u64) {
    let lim = libc::rlimit { rlim_cur: bytes, rlim_max: libc::RLIM_INFINITY };
    // SAFETY: setrlimit reads a valid struct; lowering the soft limit is always allowed.
    unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) };
}

#[test]
fn every_input_ends_in_ok_or_an_error() {
    limit_memory(6 << 30);
    let seconds: f64 = std::env::var("CUSP_FUZZ_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(25.0);
    let mut rng = Rng(std::env::var("CUSP_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5eed));
    let failures_dir = repo().join("target/fuzz-failures");
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut failures: Vec<String> = Vec::new();
    let mut report = Vec::new();
    let targets = targets();
    let (started, mut total) = (Instant::now(), 0usize);
    for t in &targets {
        // Kept regressions first, then the examples as they are, then mutants.
        let kept = repo().join("tests/fuzz").join(t.name);
        let mut regressions: Vec<Vec<u8>> = std::fs::read_dir(&kept).map(|d| d.flatten().map(|e| std::fs::read(e.path()).unwrap()).collect()).unwrap_or_default();
        regressions.extend(t.seeds.iter().cloned());
        let t0 = Instant::now();
        eprintln!("fuzzing {} ({} kept, {} examples)", t.name, regressions.len() - t.seeds.len(), t.seeds.len());
        let (mut n, mut slowest) = (0usize, Duration::ZERO);
        let mut feed = |input: &[u8], failures: &mut Vec<String>| {
            let s = Instant::now();
            if std::env::var_os("CUSP_FUZZ_TRACE").is_some() {
                let _ = std::fs::write(std::env::temp_dir().join(format!("cusp-fuzz-current-{}", t.name)), input);
            }
            if let Err(e) = catch_unwind(AssertUnwindSafe(|| (t.run)(input))) {
                let what = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
                std::fs::create_dir_all(&failures_dir).unwrap();
                let f = failures_dir.join(format!("{}-{}.bin", t.name, failures.len()));
                std::fs::write(&f, input).unwrap();
                failures.push(format!("{}: panicked ({what}); input saved as {}", t.name, f.display()));
            }
            slowest = slowest.max(s.elapsed());
            n += 1;
        };
        for r in &regressions {
            feed(r, &mut failures);
        }
        while t0.elapsed().as_secs_f64() < seconds / targets.len() as f64 && !t.seeds.is_empty() {
            let seed = &t.seeds[rng.below(t.seeds.len())];
            let input = mutate(seed, &mut rng);
            feed(&input, &mut failures);
        }
        report.push(format!("{}: {n} inputs, slowest {:.3} s", t.name, slowest.as_secs_f64()));
        total += n;
        if slowest > Duration::from_secs(10) {
            failures.push(format!("{}: an input took {:.1} s (bound 10 s)", t.name, slowest.as_secs_f64()));
        }
    }
    std::panic::set_hook(hook);
    // Straight to the process's stderr, past the test harness's capture: the count shows in
    // every run, passing or not.
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "fuzz_inputs: {total} inputs tried in {:.1} s, {} failing\n  {}", started.elapsed().as_secs_f64(), failures.len(), report.join("\n  "));
    assert!(failures.is_empty(), "{} failing input(s):\n{}", failures.len(), failures.join("\n"));
}
