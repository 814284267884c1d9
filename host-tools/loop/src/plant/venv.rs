//! The simulator's Python venv and the system libraries it needs.
//!
//! Same location and readiness marker as `scripts/setup.sh`: `$A3_VENV`, else the
//! workspace's `.venv`; ready when `.a3-ready` equals `host-tools/plant/requirements.txt`.
//! First use creates it (a few minutes, once), with a progress message.
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// `host-tools/plant/`: `plant.py` and its pinned `requirements.txt`.
pub fn plant_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../plant")
}

/// Where the venv lives: `$A3_VENV`, else `<workspace>/.venv`.
pub fn venv_dir() -> PathBuf {
    match std::env::var_os("A3_VENV") {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv"),
    }
}

/// The venv's Python interpreter.
pub fn venv_python(venv: &Path) -> PathBuf {
    venv.join("bin").join("python")
}

/// True when the venv exists and was built from the current requirements.
pub fn venv_ready(venv: &Path) -> bool {
    let req = std::fs::read(plant_dir().join("requirements.txt")).ok();
    let marker = std::fs::read(venv.join(".a3-ready")).ok();
    req.is_some() && req == marker && venv_python(venv).exists()
}

/// Make sure the venv exists; create it (with a progress message on stderr) if not.
pub fn ensure_venv(venv: &Path) -> anyhow::Result<()> {
    if venv_ready(venv) {
        return Ok(());
    }
    let req = plant_dir().join("requirements.txt");
    if !req.exists() {
        bail!("missing {}: the plant's pinned requirements", req.display());
    }
    let py = which_python()?;
    eprintln!(
        "a3: creating the simulator venv at {} (robosuite, mujoco; a few minutes, once)…",
        venv.display()
    );
    let st = Command::new(&py)
        .args(["-m", "venv"])
        .arg(venv)
        .stdout(Stdio::null())
        .status()
        .with_context(|| format!("running {py} -m venv"))?;
    if !st.success() {
        bail!(
            "`{py} -m venv {}` failed ({st}); on Debian install it with `sudo apt-get install python3-venv`",
            venv.display()
        );
    }
    let pip = venv.join("bin").join("pip");
    if !pip.exists() {
        bail!(
            "the venv at {} has no pip; on Debian install `python3-venv` (it brings ensurepip), then delete the venv and retry",
            venv.display()
        );
    }
    eprintln!("a3: pip install -r {} …", req.display());
    // pip's own progress goes to our stderr so the user sees it move.
    let st = Command::new(&pip)
        .args(["install", "--disable-pip-version-check", "-r"])
        .arg(&req)
        .stdout(Stdio::from(std::io::stderr()))
        .status()
        .with_context(|| format!("running {}", pip.display()))?;
    if !st.success() {
        bail!(
            "pip install of the plant requirements failed ({st}); see its output above (network? disk?)"
        );
    }
    std::fs::copy(&req, venv.join(".a3-ready")).context("writing the venv's .a3-ready marker")?;
    eprintln!("a3: simulator venv ready");
    Ok(())
}

fn which_python() -> anyhow::Result<String> {
    for py in ["python3", "python"] {
        if let Ok(out) = Command::new(py).arg("--version").output() {
            if out.status.success() {
                return Ok(py.to_string());
            }
        }
    }
    bail!("no python3 found on PATH: the simulator needs Python ≥ 3.9 (Debian: `sudo apt-get install python3 python3-venv`)")
}

/// Shared libraries each Debian GL package provides (the ones MuJoCo's renderers load).
const GL_LIBS: [(&str, &str); 4] = [
    ("libEGL.so.1", "libegl1"),
    ("libEGL_mesa.so.0", "libegl-mesa0"),
    ("libOSMesa.so", "libosmesa6"),
    ("libGL.so.1", "libgl1"),
];

/// Debian packages whose libraries the dynamic linker cannot find. Empty when all are
/// present or when `ldconfig` is unavailable (then the plant's own error speaks).
pub fn missing_gl_packages() -> Vec<&'static str> {
    let Ok(out) = Command::new("ldconfig")
        .arg("-p")
        .output()
        .or_else(|_| Command::new("/sbin/ldconfig").arg("-p").output())
    else {
        return Vec::new();
    };
    let dri = [
        "/usr/lib/x86_64-linux-gnu/dri",
        "/usr/lib/aarch64-linux-gnu/dri",
        "/usr/lib/dri",
    ];
    let dri_present = dri.iter().any(|d| Path::new(d).is_dir());
    missing_from_listing(&String::from_utf8_lossy(&out.stdout), dri_present)
}

/// The packages missing from an `ldconfig -p` listing (and the Mesa DRI drivers).
pub fn missing_from_listing(listing: &str, dri_present: bool) -> Vec<&'static str> {
    let mut missing: Vec<&str> = GL_LIBS
        .iter()
        .filter(|(lib, _)| !listing.contains(lib))
        .map(|(_, pkg)| *pkg)
        .collect();
    if !dri_present {
        missing.push("libgl1-mesa-dri");
    }
    missing
}

/// Fail with the package names when GL libraries are missing.
pub fn check_gl() -> anyhow::Result<()> {
    let missing = missing_gl_packages();
    if !missing.is_empty() {
        bail!(
            "the simulator's GL libraries are missing (Debian packages: {}); install them with \
             `sudo apt-get install --no-install-recommends {}` or run `bash scripts/setup.sh`",
            missing.join(" "),
            missing.join(" ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gl_check_names_the_debian_package_of_each_missing_library() {
        let all = "libEGL.so.1 (libc6,x86-64) => /lib/libEGL.so.1\n\
                   libEGL_mesa.so.0 => x\nlibOSMesa.so.8 => x\nlibGL.so.1 => x\n";
        assert!(missing_from_listing(all, true).is_empty());
        let no_osmesa = all.replace("libOSMesa.so.8", "libfoo.so");
        assert_eq!(missing_from_listing(&no_osmesa, true), ["libosmesa6"]);
        assert_eq!(
            missing_from_listing("", false),
            [
                "libegl1",
                "libegl-mesa0",
                "libosmesa6",
                "libgl1",
                "libgl1-mesa-dri"
            ]
        );
    }

    #[test]
    fn this_machine_has_the_gl_libraries_setup_installs() {
        // scripts/setup.sh installs them; if this fails, the error names the packages.
        check_gl().unwrap();
    }
}
