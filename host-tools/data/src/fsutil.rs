//! Atomic outputs: the one way the host tools write a file.
//!
//! Every file an `a3` command produces (recordings, checkpoints, a run folder's
//! CSVs and plots, snapshots; later blobs and flash images) is written beside its
//! target as `<name>.tmp-<pid>`, flushed, `fsync`ed and renamed over the target
//! only when it is complete. A command that fails, panics or is killed leaves the
//! previous file exactly as it was:
//! - an error or a panic drops the [`AtomicFile`] guard, which removes the temp file;
//! - SIGKILL (or a power cut) cannot run the guard: the target is still untouched
//!   (it is only ever replaced by `rename`, atomic within a file system), and the
//!   orphaned `<name>.tmp-<pid>` is removed by the next [`AtomicFile::create`] of the
//!   same target once process `<pid>` no longer exists (Linux: `/proc/<pid>`).
//!
//! Use [`atomic_write`] for a writer closure, [`atomic_write_bytes`] for a buffer,
//! or [`AtomicFile`] directly when the file is written over a longer time (the
//! `demos.mcap` writer holds one for the whole collection) and [`AtomicFile::commit`]
//! it at the end. Libraries that insist on a path can be given
//! [`AtomicFile::tmp_path`], but prefer encoding into memory (plots and PNGs do).
//!
//! **What an output may be** ([`check_output`], run by every command on every output
//! before it does any work, and by [`AtomicFile::create`] again):
//! - not the same file as any of the command's inputs: compared by device and inode,
//!   so a hard link, `./x` against `x` or a path through a symlinked folder count as
//!   the same file;
//! - not a symbolic link: refused, not followed (writing the link's target atomically
//!   would replace a file the user did not name; renaming over the link would turn it
//!   into a regular file);
//! - not a directory, device, FIFO or socket: refused. The atomic rename would replace
//!   the node itself (as root, `--out /dev/null` would replace the system's
//!   `/dev/null` by a regular file), and writing through it is never what a command's
//!   output is for.
use anyhow::{Context, Result};
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// A file being written beside its target; renamed over it by [`AtomicFile::commit`],
/// removed when dropped uncommitted.
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    tmp: PathBuf,
    file: Option<File>,
}

/// `<target>.tmp-<pid>`: the temp file's name for `target` in process `pid`.
pub fn tmp_path_for(target: &Path, pid: u32) -> PathBuf {
    let mut name = target.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{pid}"));
    target.with_file_name(name)
}

/// Remove `<target>.tmp-<pid>` files left by processes that no longer exist
/// (killed mid-write). Only where `/proc` tells which processes live (Linux).
fn remove_orphans(target: &Path) {
    let proc_root = Path::new("/proc/self");
    if !proc_root.exists() {
        return;
    }
    let (Some(dir), Some(name)) = (target.parent(), target.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!("{}.tmp-", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let file_name = file_name.to_string_lossy();
        let Some(pid) = file_name.strip_prefix(&prefix) else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

impl AtomicFile {
    /// Start writing `target`: creates (truncates) `<target>.tmp-<pid>` in the
    /// target's folder, which must exist. The target itself is not touched.
    pub fn create(target: impl AsRef<Path>) -> Result<AtomicFile> {
        let target = target.as_ref().to_path_buf();
        anyhow::ensure!(
            target.file_name().is_some(),
            "{} is not a file path",
            target.display()
        );
        refuse_special("", &target)?;
        remove_orphans(&target);
        let tmp = tmp_path_for(&target, std::process::id());
        let file = File::create(&tmp).with_context(|| {
            format!(
                "creating {} (the temp file beside {})",
                tmp.display(),
                target.display()
            )
        })?;
        Ok(AtomicFile {
            target,
            tmp,
            file: Some(file),
        })
    }

    /// The open temp file.
    pub fn file(&mut self) -> &mut File {
        self.file
            .as_mut()
            .expect("an AtomicFile holds its file until commit")
    }

    /// Where the bytes go until [`AtomicFile::commit`].
    pub fn tmp_path(&self) -> &Path {
        &self.tmp
    }

    /// The file this will replace.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flush, `fsync`, rename over the target, `fsync` the folder. On error the
    /// temp file is removed and the target is as it was.
    pub fn commit(mut self) -> Result<()> {
        let mut file = self.file.take().expect("commit runs once");
        let what = || format!("writing {}", self.target.display());
        file.flush().with_context(what)?;
        file.sync_all().with_context(what)?;
        drop(file);
        std::fs::rename(&self.tmp, &self.target).with_context(|| {
            format!(
                "renaming {} to {}",
                self.tmp.display(),
                self.target.display()
            )
        })?;
        // The rename is durable once the folder is synced (best effort: not every
        // platform can open a folder).
        if let Some(dir) = self.target.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        self.tmp = PathBuf::new();
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file().flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file().seek(pos)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            self.file.take();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// The kind of a file-system node that is not a regular file, for messages.
fn node_kind(ft: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_symlink() {
        "a symbolic link"
    } else if ft.is_dir() {
        "a directory"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Refuse an existing `target` that is not a regular file (see the module docs);
/// `flag` (may be empty) prefixes the message.
fn refuse_special(flag: &str, target: &Path) -> Result<()> {
    match std::fs::symlink_metadata(target) {
        Ok(m) if !m.file_type().is_file() => anyhow::bail!(
            "{flag}{}{} is {}, not a file: outputs are written as regular files only \
             (give the path of a file, or of one that does not exist yet)",
            if flag.is_empty() { "" } else { " " },
            target.display(),
            node_kind(&m.file_type())
        ),
        _ => Ok(()),
    }
}

/// Check, before any work, that `output` (given as `flag`) may be written: not the same
/// file as any of `inputs` (`(flag, path)`; inputs that do not exist are skipped), and
/// not a symlink, directory, device, FIFO or socket. The message names both flags.
pub fn check_output(flag: &str, output: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    refuse_special(flag, output)?;
    let Ok(out) = std::fs::metadata(output) else {
        return Ok(()); // does not exist yet: it cannot be an input
    };
    for (in_flag, input) in inputs {
        if let Ok(i) = std::fs::metadata(input) {
            if i.dev() == out.dev() && i.ino() == out.ino() {
                anyhow::bail!(
                    "{flag} {} is the same file as {in_flag} {}: writing it would replace \
                     the input; choose another output path",
                    output.display(),
                    input.display()
                );
            }
        }
    }
    Ok(())
}

/// Write `path` atomically: `write` fills the temp file; on `Ok` it is committed,
/// on `Err` (or a panic) it is removed and `path` keeps its previous contents.
pub fn atomic_write<T>(
    path: impl AsRef<Path>,
    write: impl FnOnce(&mut File) -> Result<T>,
) -> Result<T> {
    let mut f = AtomicFile::create(path)?;
    let out = write(f.file())?;
    f.commit()?;
    Ok(out)
}

/// Write `bytes` to `path` atomically.
pub fn atomic_write_bytes(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    atomic_write(path, |f| {
        f.write_all(bytes)
            .with_context(|| format!("writing {}", path.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect()
    }

    #[test]
    fn a_committed_write_replaces_the_file_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        std::fs::write(&p, b"old").unwrap();
        atomic_write_bytes(&p, b"new contents").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new contents");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_removes_the_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        std::fs::write(&p, b"old").unwrap();
        let err = atomic_write::<()>(&p, |f| {
            f.write_all(b"half")?;
            anyhow::bail!("disk full (simulated)")
        })
        .unwrap_err();
        assert!(err.to_string().contains("simulated"));
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_panic_mid_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        std::fs::write(&p, b"old").unwrap();
        let r = std::panic::catch_unwind(|| {
            atomic_write::<()>(&p, |f| {
                f.write_all(b"half").unwrap();
                panic!("interrupted");
            })
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn an_uncommitted_guard_is_removed_and_a_dead_processes_temp_is_swept() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.mcap");
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.write_all(b"abc").unwrap();
            assert!(f.tmp_path().exists());
        }
        assert!(!p.exists());
        assert!(leftovers(dir.path()).is_empty());
        // A temp of a process that no longer exists (pid beyond the kernel's
        // maximum) is swept; one of this process's other targets is not.
        let orphan = tmp_path_for(&p, 4_194_999);
        std::fs::write(&orphan, b"torn").unwrap();
        let other = tmp_path_for(&dir.path().join("y.mcap"), 4_194_999);
        std::fs::write(&other, b"keep").unwrap();
        AtomicFile::create(&p).unwrap().commit().unwrap();
        assert!(!orphan.exists());
        assert!(other.exists());
        assert_eq!(std::fs::read(&p).unwrap(), b"");
    }

    #[test]
    fn a_missing_folder_or_a_directory_target_is_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let err = AtomicFile::create(dir.path().join("no/such/dir/f")).unwrap_err();
        assert!(format!("{err:#}").contains("no/such/dir"), "{err:#}");
        let err = AtomicFile::create(dir.path()).unwrap_err();
        assert!(err.to_string().contains("directory"), "{err}");
    }

    #[test]
    fn an_output_that_is_an_input_by_any_name_is_refused_and_the_input_kept() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("ckpt.safetensors");
        std::fs::write(&input, b"weights").unwrap();
        let hard = dir.path().join("hard-link");
        std::fs::hard_link(&input, &hard).unwrap();
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let dotted = sub.join("..").join("ckpt.safetensors");
        for out in [&input, &hard, &dotted] {
            let err = check_output("--out", out, &[("--checkpoint", &input)]).unwrap_err();
            let msg = format!("{err:#}");
            assert!(
                msg.contains("--out") && msg.contains("--checkpoint"),
                "{msg}"
            );
            assert!(msg.contains("same file"), "{msg}");
        }
        assert_eq!(std::fs::read(&input).unwrap(), b"weights");
        // Another file, or one that does not exist yet, is fine; so is a missing input.
        let other = dir.path().join("model.a3b");
        check_output("--out", &other, &[("--checkpoint", &input)]).unwrap();
        std::fs::write(&other, b"old blob").unwrap();
        check_output(
            "--out",
            &other,
            &[
                ("--checkpoint", &input),
                ("--calib", &dir.path().join("none")),
            ],
        )
        .unwrap();
    }

    #[test]
    fn symlinks_fifos_devices_and_folders_are_refused_as_outputs_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("real.bin");
        std::fs::write(&target, b"keep").unwrap();
        let link = dir.path().join("link.bin");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let fifo = dir.path().join("fifo");
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let cases: [(&Path, &str); 4] = [
            (&link, "symbolic link"),
            (&fifo, "FIFO"),
            (Path::new("/dev/null"), "character device"),
            (dir.path(), "directory"),
        ];
        for (out, kind) in cases {
            let err = check_output("--out", out, &[]).unwrap_err();
            assert!(format!("{err:#}").contains(kind), "{out:?}: {err:#}");
            let err = atomic_write_bytes(out, b"new").unwrap_err();
            assert!(format!("{err:#}").contains(kind), "{out:?}: {err:#}");
        }
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert!(std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo());
        assert!(std::fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device());
        assert_eq!(std::fs::read(&target).unwrap(), b"keep");
        assert!(leftovers(dir.path()).is_empty());
    }
}
