//! Running the `coray` binary from its integration tests.
//!
//! Cargo names the binary only to the tests of the crate that builds it
//! (`env!("CARGO_BIN_EXE_coray")`), so the caller passes the path:
//!
//! ```no_run
//! use coray_testkit::cli::Coray;
//! use coray_testkit::cli::{on, s};
//! const CORAY: Coray = Coray::new("target/debug/coray"); // env!("CARGO_BIN_EXE_coray") in a test
//! let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "16x12"]);
//! let log = CORAY.ok(&on("render", &g.scene, &g.view, &["-o", s(&g.dir().join("a.png"))]));
//! ```

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `coray` binary at a path.
#[derive(Clone, Copy, Debug)]
pub struct Coray {
    exe: &'static str,
}

impl Coray {
    /// The binary at `exe` (a test's `env!("CARGO_BIN_EXE_coray")`).
    pub const fn new(exe: &'static str) -> Coray {
        Coray { exe }
    }

    /// A command for the binary, to add environment variables or pipes to.
    pub fn command(&self) -> Command {
        Command::new(self.exe)
    }

    /// Runs `coray args...` and returns what it did, whatever that was.
    pub fn run(&self, args: &[&str]) -> Output {
        self.command().args(args).output().expect("runs")
    }

    /// Runs `coray args...`, which must succeed; returns its stderr followed by its stdout.
    pub fn ok(&self, args: &[&str]) -> String {
        let o = self.run(args);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "coray {args:?} failed: {err}");
        err + &String::from_utf8_lossy(&o.stdout)
    }

    /// Runs `coray args...`, which must fail with exit status 1 and a message containing
    /// `want`, without panicking.
    pub fn fails(&self, args: &[&str], want: &str) {
        let o = self.run(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "coray {args:?}: {err}");
        assert!(err.contains(want), "coray {args:?}: expected \"{want}\" in: {err}");
        assert!(!err.contains("internal error"), "{err}");
    }

    /// `coray gen name -o DIR args...` into a new temporary folder DIR.
    pub fn gen(&self, name: &str, args: &[&str]) -> Generated {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let mut all = vec!["gen", name, "-o", s(dir.path())];
        all.extend(args);
        let log = self.ok(&all);
        let (scene, view) =
            (dir.path().join(format!("{name}.scene")), dir.path().join(format!("{name}.view")));
        Generated { dir, scene, view, log }
    }
}

/// What [`Coray::gen`] wrote: a scene and its view in a temporary folder (removed on drop).
pub struct Generated {
    pub dir: tempfile::TempDir,
    pub scene: PathBuf,
    pub view: PathBuf,
    /// What `coray gen` printed.
    pub log: String,
}

impl Generated {
    /// The folder.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

/// A path as an argument (test paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// `cmd -s scene -v view args...`: a command line on one scene and its view.
pub fn on<'a>(cmd: &'a str, scene: &'a Path, view: &'a Path, args: &[&'a str]) -> Vec<&'a str> {
    let mut all = vec![cmd, "-s", s(scene), "-v", s(view)];
    all.extend(args);
    all
}
