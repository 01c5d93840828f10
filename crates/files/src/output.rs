//! Outputs that never destroy an input (issue 12, class 1).
//!
//! What a check relies on: two paths are the same file when `stat(2)` of each (following
//! symlinks) gives the same device and inode, which covers symlinks, hard links, `./a/../a`,
//! relative and absolute spellings and bind mounts of one filesystem. An output is refused
//! when it is the same file as any input, with or without `force`; an output that exists is
//! refused unless `force`. Writing goes to a temporary file in the target's folder (same
//! filesystem) that is renamed over the target when complete, so an interrupted write leaves
//! the target as it was; without `force` the rename is a no-clobber link (a file that appears
//! at the target meanwhile is not replaced). A target that is a symlink is replaced by the
//! file (the symlink's target is not written through).

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Why an output cannot be written. Each variant names the files concerned.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output resolves to the same file as an input.
    #[error(
        "output {output} is the same file as the input {input} (same device and inode): writing it would destroy the input; choose another output path"
    )]
    SameAsInput {
        /// The output path as given.
        output: PathBuf,
        /// The input path as given.
        input: PathBuf,
    },
    /// The output exists and `force` was not given.
    #[error("output {path} exists; pass --force to replace it")]
    Exists {
        /// The output.
        path: PathBuf,
    },
    /// The output is a directory.
    #[error("output {path} is a directory; give a file name")]
    IsDirectory {
        /// The output.
        path: PathBuf,
    },
    /// Another process holds the lock of the recording in progress.
    #[error(
        "{partial} is locked: another process is writing the recording {target}; choose another --out or wait for it to end"
    )]
    Locked {
        /// The `.partial` file.
        partial: PathBuf,
        /// The recording it becomes.
        target: PathBuf,
    },
    /// A `.partial` file of a run that did not finish is in the way.
    #[error(
        "{partial} is left from a recording that did not finish (recover it with `hitchbench recover {partial} NEW.mcap`); pass --force to replace it"
    )]
    StalePartial {
        /// The `.partial` file.
        partial: PathBuf,
    },
    /// An I/O operation failed.
    #[error("{path}: {action}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done (`"creating a temporary file in the output folder"`).
        action: &'static str,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

fn io_err<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(io::Error) -> OutputError + 'a {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

/// Device and inode of the file `path` resolves to (through symlinks); `None` if it does not
/// exist (or a symlink dangles).
pub fn file_id(path: &Path) -> io::Result<Option<(u64, u64)>> {
    match std::fs::metadata(path) {
        Ok(m) => Ok(Some((m.dev(), m.ino()))),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e),
    }
}

/// Whether `a` and `b` are the same existing file (same device and inode).
pub fn same_file(a: &Path, b: &Path) -> io::Result<bool> {
    Ok(match (file_id(a)?, file_id(b)?) {
        (Some(x), Some(y)) => x == y,
        _ => false,
    })
}

/// Checks one output against the inputs and, unless `force`, against an existing file. Nothing
/// is written. Inputs that do not exist are ignored (they cannot be destroyed).
pub fn check_output(out: &Path, inputs: &[&Path], force: bool) -> Result<(), OutputError> {
    if let Some(id) = file_id(out).map_err(io_err(out, "checking the output"))? {
        for input in inputs {
            if file_id(input).map_err(io_err(input, "checking an input"))? == Some(id) {
                return Err(OutputError::SameAsInput {
                    output: out.to_path_buf(),
                    input: input.to_path_buf(),
                });
            }
        }
    }
    match std::fs::symlink_metadata(out) {
        Ok(m) => {
            if std::fs::metadata(out).is_ok_and(|m| m.is_dir()) || m.is_dir() {
                return Err(OutputError::IsDirectory {
                    path: out.to_path_buf(),
                });
            }
            if !force {
                return Err(OutputError::Exists {
                    path: out.to_path_buf(),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(out, "checking the output")(e)),
    }
}

/// [`check_output`] for a recording, which is written as `<out>.partial` first: that name must
/// not be an input either (`run --field-from X.partial --out X` would truncate its input).
pub fn check_recording_output(
    out: &Path,
    inputs: &[&Path],
    force: bool,
) -> Result<(), OutputError> {
    check_output(out, inputs, force)?;
    let partial = partial_path(out);
    if let Some(id) = file_id(&partial).map_err(io_err(&partial, "checking the output"))? {
        for input in inputs {
            if file_id(input).map_err(io_err(input, "checking an input"))? == Some(id) {
                return Err(OutputError::SameAsInput {
                    output: partial,
                    input: input.to_path_buf(),
                });
            }
        }
    }
    Ok(())
}

/// [`check_output`] for several outputs; outputs are also checked against each other (two
/// outputs that are one file would overwrite each other).
pub fn check_outputs(outs: &[&Path], inputs: &[&Path], force: bool) -> Result<(), OutputError> {
    for (i, out) in outs.iter().enumerate() {
        check_output(out, inputs, force)?;
        for other in outs.iter().skip(i + 1) {
            if same_target(out, other) {
                return Err(OutputError::SameAsInput {
                    output: other.to_path_buf(),
                    input: out.to_path_buf(),
                });
            }
        }
    }
    Ok(())
}

/// Two output paths that name the same place (existing: same inode; else the same absolute
/// path after `..` folding of the existing parent).
fn same_target(a: &Path, b: &Path) -> bool {
    if same_file(a, b).unwrap_or(false) {
        return true;
    }
    match (resolved(a), resolved(b)) {
        (Some(x), Some(y)) => x == y,
        _ => false,
    }
}

/// The canonical parent plus the file name (for paths that do not exist yet).
fn resolved(p: &Path) -> Option<PathBuf> {
    let name = p.file_name()?;
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(parent.canonicalize().ok()?.join(name))
}

/// `<path>.partial`: where a recording is written until it is finalised.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s: OsString = path.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}

/// `path`, or `<stem>-1.<ext>`, `<stem>-2.<ext>`, ... : the first that neither exists nor has a
/// `.partial` beside it (default, timestamped recording names never collide).
pub fn unique_path(path: &Path) -> PathBuf {
    let taken = |p: &Path| {
        std::fs::symlink_metadata(p).is_ok() || std::fs::symlink_metadata(partial_path(p)).is_ok()
    };
    if !taken(path) {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    for n in 1u32.. {
        let p = path.with_file_name(format!("{stem}-{n}{ext}"));
        if !taken(&p) {
            return p;
        }
    }
    path.to_path_buf()
}

fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Moves `from` to `to`: a rename with `force`, else a no-clobber hard link plus unlink (a
/// rename where the filesystem has no hard links, after checking the target is still free).
fn move_into_place(from: &Path, to: &Path, force: bool) -> Result<(), OutputError> {
    if force {
        return std::fs::rename(from, to)
            .map_err(io_err(to, "renaming the finished file into place"));
    }
    match std::fs::hard_link(from, to) {
        Ok(()) => std::fs::remove_file(from).map_err(io_err(from, "removing the temporary name")),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Err(OutputError::Exists {
            path: to.to_path_buf(),
        }),
        Err(_) => {
            if std::fs::symlink_metadata(to).is_ok() {
                return Err(OutputError::Exists {
                    path: to.to_path_buf(),
                });
            }
            std::fs::rename(from, to).map_err(io_err(to, "renaming the finished file into place"))
        }
    }
}

/// An output written to a temporary file in the target's folder and renamed into place by
/// [`AtomicFile::commit`]. Dropped without commit, the temporary file is removed and the target
/// is untouched.
#[derive(Debug)]
pub struct AtomicFile {
    tmp: tempfile::NamedTempFile,
    target: PathBuf,
    force: bool,
}

impl AtomicFile {
    /// Creates the temporary file (and the target's folders). Call [`check_output`] first.
    pub fn create(target: &Path, force: bool) -> Result<AtomicFile, OutputError> {
        let dir = parent_dir(target);
        std::fs::create_dir_all(dir).map_err(io_err(dir, "creating the output folder"))?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // The mode a plain `File::create` gives (0o666 less the umask), not the temporary
        // file's private 0o600: the output is the user's file, like any other they write.
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666))
            .tempfile_in(dir)
            .map_err(io_err(
                dir,
                "creating a temporary file in the output folder",
            ))?;
        Ok(AtomicFile {
            tmp,
            target: target.to_path_buf(),
            force,
        })
    }

    /// The target path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// The temporary file's path (for a writer that opens the file itself).
    pub fn temp_path(&self) -> &Path {
        self.tmp.path()
    }

    /// Flushes, syncs and renames the file into place.
    pub fn commit(mut self) -> Result<(), OutputError> {
        let target = self.target.clone();
        self.tmp
            .flush()
            .map_err(io_err(&target, "writing the output"))?;
        self.tmp
            .as_file()
            .sync_all()
            .map_err(io_err(&target, "writing the output"))?;
        let tmp_path = self.tmp.path().to_path_buf();
        // Keep the file past the guard, then move it; on failure remove it.
        let (_, kept) = self
            .tmp
            .keep()
            .map_err(|e| io_err(&target, "keeping the temporary file")(e.error))?;
        let r = move_into_place(&kept, &target, self.force);
        if r.is_err() {
            let _ = std::fs::remove_file(&tmp_path);
        }
        r
    }

    /// Writes `bytes` to `target` in one go: [`check_output`] against `inputs`, temporary file,
    /// rename.
    pub fn write_all(
        target: &Path,
        inputs: &[&Path],
        force: bool,
        bytes: &[u8],
    ) -> Result<(), OutputError> {
        check_output(target, inputs, force)?;
        let mut f = AtomicFile::create(target, force)?;
        f.write_all(bytes)
            .map_err(io_err(target, "writing the output"))?;
        f.commit()
    }
}

impl io::Seek for AtomicFile {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        self.tmp.seek(pos)
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.tmp.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.tmp.flush()
    }
}

/// A recording in progress: `<target>.partial`, exclusively locked while this value (or a
/// clone of its file) is alive; [`LockedPartial::commit`] renames it to the target.
#[derive(Debug)]
pub struct LockedPartial {
    file: File,
    partial: PathBuf,
    target: PathBuf,
    force: bool,
}

impl LockedPartial {
    /// Opens and locks `<target>.partial` (creating folders), without truncating it before the
    /// lock is held: a second process with the same target fails with [`OutputError::Locked`]
    /// and leaves the first's file alone. A `.partial` left by a killed run is refused unless
    /// `force` ([`OutputError::StalePartial`]); an existing target is refused unless `force`.
    pub fn create(target: &Path, force: bool) -> Result<LockedPartial, OutputError> {
        let partial = partial_path(target);
        let dir = parent_dir(target);
        std::fs::create_dir_all(dir).map_err(io_err(dir, "creating the recordings folder"))?;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&partial)
            .map_err(io_err(&partial, "creating the recording"))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(OutputError::Locked {
                    partial,
                    target: target.to_path_buf(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(io_err(&partial, "locking the recording")(e));
            }
        }
        let len = file
            .metadata()
            .map_err(io_err(&partial, "checking the recording"))?
            .len();
        if len > 0 && !force {
            return Err(OutputError::StalePartial { partial });
        }
        if std::fs::symlink_metadata(target).is_ok() && !force {
            if len == 0 {
                let _ = std::fs::remove_file(&partial);
            }
            return Err(OutputError::Exists {
                path: target.to_path_buf(),
            });
        }
        file.set_len(0)
            .map_err(io_err(&partial, "truncating the recording"))?;
        Ok(LockedPartial {
            file,
            partial,
            target: target.to_path_buf(),
            force,
        })
    }

    /// A handle on the locked file for writing (it shares the lock).
    pub fn file(&self) -> Result<File, OutputError> {
        self.file
            .try_clone()
            .map_err(io_err(&self.partial, "opening the recording"))
    }

    /// `<target>.partial`.
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// The final name.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Renames the finished `.partial` to the target (the lock ends when every handle of the
    /// file is closed).
    pub fn commit(&self) -> Result<(), OutputError> {
        move_into_place(&self.partial, &self.target, self.force)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::os::unix::fs::symlink;

    #[test]
    fn output_gets_the_mode_of_a_plainly_created_file() {
        use std::os::unix::fs::PermissionsExt as _;
        let d = tempfile::tempdir().unwrap();
        let plain = d.path().join("plain");
        std::fs::File::create(&plain).unwrap();
        let target = d.path().join("out.txt");
        AtomicFile::write_all(&target, &[], false, b"x").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&target), mode(&plain));
    }

    #[test]
    fn symlink_and_hard_link_of_an_input_are_refused_even_with_force() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a.mcap");
        std::fs::write(&a, b"input").unwrap();
        let s = d.path().join("s.mcap");
        symlink(&a, &s).unwrap();
        let h = d.path().join("h.mcap");
        std::fs::hard_link(&a, &h).unwrap();
        for out in [&s, &h, &a] {
            for force in [false, true] {
                let e = check_output(out, &[&a], force).unwrap_err();
                assert!(matches!(e, OutputError::SameAsInput { .. }), "{e}");
                let e = AtomicFile::write_all(out, &[&a], force, b"x").unwrap_err();
                assert!(matches!(e, OutputError::SameAsInput { .. }), "{e}");
            }
        }
        assert_eq!(std::fs::read(&a).unwrap(), b"input");
    }

    #[test]
    fn an_existing_output_is_refused_without_force_and_replaced_with_it() {
        let d = tempfile::tempdir().unwrap();
        let o = d.path().join("o.csv");
        AtomicFile::write_all(&o, &[], false, b"one").unwrap();
        let e = AtomicFile::write_all(&o, &[], false, b"two").unwrap_err();
        assert!(matches!(e, OutputError::Exists { .. }), "{e}");
        assert_eq!(std::fs::read(&o).unwrap(), b"one");
        AtomicFile::write_all(&o, &[], true, b"two").unwrap();
        assert_eq!(std::fs::read(&o).unwrap(), b"two");
        // No temporary file left behind.
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_second_writer_of_one_recording_is_refused_while_the_first_holds_it() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("r.mcap");
        let first = LockedPartial::create(&t, false).unwrap();
        first.file().unwrap().write_all(b"first").unwrap();
        let e = LockedPartial::create(&t, true).unwrap_err();
        assert!(matches!(e, OutputError::Locked { .. }), "{e}");
        assert_eq!(std::fs::read(first.partial()).unwrap(), b"first");
        first.commit().unwrap();
        drop(first);
        assert_eq!(std::fs::read(&t).unwrap(), b"first");
        let e = LockedPartial::create(&t, false).unwrap_err();
        assert!(matches!(e, OutputError::Exists { .. }), "{e}");
        assert!(!partial_path(&t).exists());
    }

    #[test]
    fn a_stale_partial_is_kept_unless_forced() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("k.mcap");
        std::fs::write(partial_path(&t), b"killed run").unwrap();
        let e = LockedPartial::create(&t, false).unwrap_err();
        assert!(matches!(e, OutputError::StalePartial { .. }), "{e}");
        assert_eq!(std::fs::read(partial_path(&t)).unwrap(), b"killed run");
        assert_eq!(unique_path(&t), d.path().join("k-1.mcap"));
    }

    /// One file under many names.
    #[derive(Debug, Clone, Copy)]
    enum Name {
        Plain,
        Absolute,
        DotDot,
        Symlink,
        HardLink,
        SymlinkToSymlink,
        Other,
        Missing,
    }

    fn name_strategy() -> impl Strategy<Value = Name> {
        prop_oneof![
            Just(Name::Plain),
            Just(Name::Absolute),
            Just(Name::DotDot),
            Just(Name::Symlink),
            Just(Name::HardLink),
            Just(Name::SymlinkToSymlink),
            Just(Name::Other),
            Just(Name::Missing),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// Random (output, inputs, force) over names of the same files: writing through
        /// `AtomicFile::write_all` never changes an input's content, and is refused exactly
        /// when the output is one of the inputs (or exists without force).
        #[test]
        fn outputs_never_change_an_input(
            out in name_strategy(),
            ins in proptest::collection::vec(name_strategy(), 1..4),
            force in any::<bool>(),
        ) {
            let d = tempfile::tempdir().unwrap();
            let root = d.path().canonicalize().unwrap();
            std::fs::create_dir(root.join("a")).unwrap();
            let a = root.join("a/in.toml");
            std::fs::write(&a, b"the input").unwrap();
            let other = root.join("other.toml");
            std::fs::write(&other, b"other input").unwrap();
            symlink(&a, root.join("s")).unwrap();
            symlink(root.join("s"), root.join("ss")).unwrap();
            std::fs::hard_link(&a, root.join("h")).unwrap();
            let path = |n: Name| -> PathBuf {
                match n {
                    Name::Plain => root.join("a/in.toml"),
                    Name::Absolute => a.clone(),
                    Name::DotDot => root.join("a/../a/./in.toml"),
                    Name::Symlink => root.join("s"),
                    Name::HardLink => root.join("h"),
                    Name::SymlinkToSymlink => root.join("ss"),
                    Name::Other => other.clone(),
                    Name::Missing => root.join("new.out"),
                }
            };
            let is_a = |n: Name| !matches!(n, Name::Other | Name::Missing);
            let out_p = path(out);
            let in_ps: Vec<PathBuf> = ins.iter().map(|&n| path(n)).collect();
            let in_refs: Vec<&Path> = in_ps.iter().map(PathBuf::as_path).collect();
            let r = AtomicFile::write_all(&out_p, &in_refs, force, b"OUTPUT");
            let same = ins.iter().any(|&n| match out {
                Name::Other => matches!(n, Name::Other),
                Name::Missing => false,
                _ => is_a(n),
            });
            if ins.iter().any(|&n| is_a(n)) {
                prop_assert_eq!(std::fs::read(&a).unwrap(), b"the input".to_vec());
            }
            if ins.iter().any(|n| matches!(n, Name::Other)) {
                prop_assert_eq!(std::fs::read(&other).unwrap(), b"other input".to_vec());
            }
            if same {
                let refused = matches!(r, Err(OutputError::SameAsInput { .. }));
                prop_assert!(refused, "{:?}", r);
            } else if matches!(out, Name::Missing) || force {
                prop_assert!(r.is_ok(), "{:?}", r);
            } else {
                let refused = matches!(r, Err(OutputError::Exists { .. }));
                prop_assert!(refused, "{:?}", r);
            }
        }
    }
}
