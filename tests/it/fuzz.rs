//! A bounded fuzz run of every reader of an untrusted file
//! (`scaredc::domain::fuzz::READERS`), on stable: seeded mutations of small
//! valid seeds (truncations, bit flips, length fields set huge, numbers
//! turned into NaN, lines dropped, a `.tar.gz`'s tar mutated under a valid
//! gzip), a fixed number of executions per reader from a fixed RNG seed, so
//! a run is reproducible. It asserts, for every execution: no panic, no
//! single allocation beyond what the file can justify (a global allocator
//! measures each execution's largest), and no hang (a watchdog).
//!
//! Seeds (`scaredc::domain::fuzz::seeds`): the repository's real fixtures
//! (SCARED's `frame_data000000.json`, an OpenCV-written calibration, a
//! COLMAP model: `tests/fixtures/`) and small files the library's own
//! writers make. Long runs: the `cargo fuzz` targets in `fuzz/` call the
//! same readers (`fuzz/README.md`). Every crash found is a regression test
//! named after it (in the reader's module).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use scaredc::domain::fuzz::{Reader, seeds};

/// Executions per reader: about a minute for all of them on 2 busy cores.
const EXECUTIONS: u64 = 2500;
/// Any single allocation above this, on a fuzzing thread, is refused (the
/// process then aborts with the message below): the machine's memory is
/// not the fuzzer's to take.
const REFUSE_ABOVE: usize = 1 << 30;

/// The system allocator, measuring the largest single allocation of the
/// current thread while it fuzzes.
struct Measuring;

thread_local! {
    /// The reader this thread fuzzes, named when an allocation is refused.
    static READER: Cell<&'static str> = const { Cell::new("") };
    static FUZZING: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the bookkeeping only touches
// const-initialised thread-locals without destructors.
unsafe impl GlobalAlloc for Measuring {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if note(layout.size()) {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if note(layout.size()) {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if note(new_size) {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Records an allocation of `size` bytes; true if it must be refused.
fn note(size: usize) -> bool {
    if !FUZZING.with(|f| f.get()) {
        return false;
    }
    LARGEST.with(|l| l.set(l.get().max(size)));
    if size <= REFUSE_ABOVE {
        return false;
    }
    let name = READER.with(|r| r.get());
    let msg: [&[u8]; 3] = [
        b"fuzz: reader ",
        name.as_bytes(),
        b" asked for more than 1 GiB at once (an unchecked length field): refused, so the run aborts\n",
    ];
    for m in msg {
        // SAFETY: write(2) of a valid buffer to stderr (no allocation here).
        unsafe { libc::write(2, m.as_ptr().cast(), m.len()) };
    }
    true
}

#[global_allocator]
static ALLOC: Measuring = Measuring;

/// xorshift64*: a fixed seed gives the same run everywhere.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// Values a length or count field is set to.
const HUGE: [u64; 9] = [
    0,
    1,
    0x7f,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x0010_0000_0000,
    u64::MAX,
];
const TEXT_NUMBERS: [&str; 8] = [
    "nan",
    "-inf",
    "1e309",
    "-0",
    "99999999999999999999",
    "",
    "1e-320",
    "4294967296",
];

/// One mutation of `b`.
fn mutate_once(rng: &mut Rng, b: &mut Vec<u8>, text: bool) {
    let len = b.len();
    match rng.below(if text { 9 } else { 7 }) {
        0 => b.truncate(rng.below(len + 1)),
        1 => {
            for _ in 0..=rng.below(8) {
                if len > 0 {
                    let i = rng.below(len);
                    b[i] ^= 1 << rng.below(8);
                }
            }
        }
        2 => {
            for _ in 0..=rng.below(4) {
                if len > 0 {
                    let i = rng.below(len);
                    b[i] = rng.next() as u8;
                }
            }
        }
        3 | 4 => {
            // A length field set huge: 2, 4 or 8 bytes, either byte order.
            let width = [2, 4, 8][rng.below(3)];
            if len >= width {
                let at = rng.below(len - width + 1);
                let v = HUGE[rng.below(HUGE.len())];
                let bytes = if rng.below(2) == 0 {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
                let src = if bytes[0] == 0 && v != 0 {
                    &bytes[8 - width..]
                } else {
                    &bytes[..width]
                };
                b[at..at + width].copy_from_slice(src);
            }
        }
        5 => {
            let at = rng.below(len + 1);
            let n = rng.below((len - at).min(64) + 1);
            b.drain(at..at + n);
        }
        6 => {
            if len > 0 {
                let from = rng.below(len);
                let n = rng.below((len - from).min(64)) + 1;
                let chunk = b[from..from + n].to_vec();
                let at = rng.below(len + 1);
                b.splice(at..at, chunk);
            }
        }
        7 => replace_number(rng, b),
        _ => drop_line(rng, b),
    }
}

/// A number in a text file turned into NaN, an infinity, a huge value...
fn replace_number(rng: &mut Rng, b: &mut Vec<u8>) {
    let starts: Vec<usize> = (0..b.len())
        .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_alphanumeric()))
        .collect();
    if starts.is_empty() {
        return;
    }
    let s = starts[rng.below(starts.len())];
    let e = (s..b.len())
        .find(|&i| !(b[i].is_ascii_digit() || b".eE+-".contains(&b[i])))
        .unwrap_or(b.len());
    let with = TEXT_NUMBERS[rng.below(TEXT_NUMBERS.len())]
        .as_bytes()
        .to_vec();
    b.splice(s..e, with);
}

fn drop_line(rng: &mut Rng, b: &mut Vec<u8>) {
    let ends: Vec<usize> = (0..b.len()).filter(|&i| b[i] == b'\n').collect();
    if ends.len() < 2 {
        return;
    }
    let k = rng.below(ends.len() - 1);
    b.drain(ends[k] + 1..=ends[k + 1]);
}

fn gunzip(b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(b), &mut out).unwrap();
    out
}

fn gzip(b: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut e, b).unwrap();
    e.finish().unwrap()
}

/// One fuzz input from `seed`: 1-3 mutations; for a `.tar.gz`, most often
/// of the tar under a valid gzip (else every input is only a CRC error).
fn mutate(rng: &mut Rng, seed: &[u8], file: &str) -> Vec<u8> {
    let text = file.ends_with(".yaml") || file.ends_with(".json") || file.ends_with(".txt");
    let tar = file.ends_with(".tar.gz") && rng.below(4) != 0;
    let mut b = if tar { gunzip(seed) } else { seed.to_vec() };
    for _ in 0..=rng.below(3) {
        let as_text = text || tar && rng.below(2) == 0;
        mutate_once(rng, &mut b, as_text);
    }
    if tar { gzip(&b) } else { b }
}

/// What a reader's run found.
#[derive(Default)]
struct Found {
    executions: u64,
    errors: u64,
    panics: Vec<String>,
    /// (bytes asked at once, input length)
    allocations: Vec<(usize, usize)>,
}

/// The largest single allocation an input of `len` bytes may cause: what
/// the pipeline's images decode to (a compressed 1280x1024 float image from
/// a small file), never what a length field claims.
fn allocation_bound(len: usize) -> usize {
    (64 << 20) + 64 * len
}

fn fuzz_reader(
    r: &'static Reader,
    seed: Vec<u8>,
    dir: PathBuf,
    progress: Arc<AtomicU64>,
    current: Arc<Mutex<Vec<u8>>>,
) -> Found {
    // A fixed seed per reader (from its name: adding a reader changes no other's run).
    let mut rng = Rng(blake3::hash(r.name.as_bytes()).as_bytes()[..8]
        .iter()
        .fold(0x5ca7_edc0_u64, |a, &b| a.rotate_left(8) ^ b as u64)
        | 1);
    let mut found = Found::default();
    READER.with(|c| c.set(r.name));
    for _ in 0..EXECUTIONS {
        let input = mutate(&mut rng, &seed, r.file);
        *current.lock().unwrap() = input.clone();
        LARGEST.with(|l| l.set(0));
        FUZZING.with(|f| f.set(true));
        let result = std::panic::catch_unwind(|| r.run(&dir, &input));
        FUZZING.with(|f| f.set(false));
        let largest = LARGEST.with(|l| l.get());
        match result {
            Ok(Ok(())) => {}
            Ok(Err(_)) => found.errors += 1,
            Err(p) => {
                let what = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                let saved = save_crash(r, &input);
                found.panics.push(format!("{what} (input {saved})"));
            }
        }
        if largest > allocation_bound(input.len()) {
            save_crash(r, &input);
            found.allocations.push((largest, input.len()));
        }
        found.executions += 1;
        progress.fetch_add(1, Ordering::SeqCst);
    }
    found
}

/// Keeps a crashing input for the regression test, beside the build.
fn save_crash(r: &Reader, input: &[u8]) -> String {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("fuzz-crashes")
        .join(r.name);
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(blake3::hash(input).to_hex().as_str());
    std::fs::write(&p, input).unwrap();
    p.display().to_string()
}

#[test]
fn every_reader_survives_a_bounded_fuzz_run_without_panic_huge_allocation_or_hang() {
    let tmp = tempfile::tempdir().unwrap();
    let fixtures = crate::support::repo().join("tests/fixtures");
    let model = fixtures.join(seeds::COLMAP_MODEL);
    let mut workers = Vec::new();
    for (r, seed) in seeds::seeds(&fixtures, tmp.path()).unwrap() {
        let dir = tmp.path().join(r.name);
        std::fs::create_dir_all(&dir).unwrap();
        r.setup(&dir, &model).unwrap();
        // The seed itself must read: mutations then start from a valid file.
        assert_eq!(
            r.run(&dir, &seed),
            Ok(()),
            "the seed of {} does not read",
            r.name
        );
        let progress = Arc::new(AtomicU64::new(0));
        let current = Arc::new(Mutex::new(Vec::new()));
        let (p, c) = (progress.clone(), current.clone());
        let handle = std::thread::spawn(move || fuzz_reader(r, seed, dir, p, c));
        workers.push((r, handle, progress, current));
    }
    let mut report = Vec::new();
    let mut problems = Vec::new();
    for (r, handle, progress, current) in workers {
        // Watchdog: an execution that stops the count for 20 s hangs.
        let (mut last, mut since) = (0, Instant::now());
        while !handle.is_finished() {
            let now = progress.load(Ordering::SeqCst);
            if now != last {
                (last, since) = (now, Instant::now());
            }
            if since.elapsed() > Duration::from_secs(20) {
                let saved = save_crash(r, &current.lock().unwrap());
                panic!("{} hangs on an input (saved as {saved})", r.name);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let f = handle.join().unwrap();
        report.push(format!(
            "{:22} {} executions, {} errors, {} panics, {} huge allocations",
            r.name,
            f.executions,
            f.errors,
            f.panics.len(),
            f.allocations.len()
        ));
        assert_eq!(f.executions, EXECUTIONS);
        // Garbage must be refused: most mutations are errors.
        assert!(
            f.errors > EXECUTIONS / 5,
            "{}: only {} of {EXECUTIONS} inputs failed",
            r.name,
            f.errors
        );
        for p in &f.panics {
            problems.push(format!("{}: panic: {p}", r.name));
        }
        for (asked, len) in &f.allocations {
            problems.push(format!(
                "{}: allocated {asked} bytes at once for a {len}-byte file",
                r.name
            ));
        }
    }
    println!("{}", report.join("\n"));
    problems.dedup();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// Every reader has its `cargo fuzz` target (`fuzz/fuzz_targets/<name>.rs`,
/// declared in `fuzz/Cargo.toml`, fuzzing that reader), and every target
/// is a reader's: the long runs cover what the bounded run covers.
#[test]
fn every_reader_has_a_cargo_fuzz_target_and_every_target_a_reader() {
    let fuzz = crate::support::repo().join("fuzz");
    let manifest = std::fs::read_to_string(fuzz.join("Cargo.toml")).unwrap();
    let mut targets: Vec<String> = std::fs::read_dir(fuzz.join("fuzz_targets"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    targets.sort();
    let mut names: Vec<String> = scaredc::domain::fuzz::READERS
        .iter()
        .map(|r| format!("{}.rs", r.name))
        .collect();
    names.sort();
    assert_eq!(targets, names);
    for r in scaredc::domain::fuzz::READERS {
        let n = r.name;
        assert!(
            manifest.contains(&format!("name = \"{n}\"\npath = \"fuzz_targets/{n}.rs\"")),
            "fuzz/Cargo.toml has no [[bin]] {n}"
        );
        let src = std::fs::read_to_string(fuzz.join(format!("fuzz_targets/{n}.rs"))).unwrap();
        assert!(
            src.contains(&format!("scaredc_fuzz::run(\"{n}\", data)")),
            "fuzz_targets/{n}.rs does not fuzz {n}"
        );
    }
}
