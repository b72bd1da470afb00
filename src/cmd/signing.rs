//! What metrics, compare and report share: an output directory written whole or not at all,
//! with a manifest of every output and input, signed when a key is given (the `audit`
//! crate does the writing; this adds the program's identity and the `--out` hint); and the
//! `keygen` and `verify-report` commands.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `--sign-key KEY`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SignArgs {
    /// Sign the directory's manifest with this secret key (from `sitecap keygen`).
    #[arg(long, value_name = "KEY")]
    pub sign_key: Option<PathBuf>,
    /// Also push the directory into this store (local directory or s3://; docs/archive.md).
    #[arg(long, value_name = "URI")]
    pub archive: Option<String>,
}

impl SignArgs {
    /// The key, read before any work so that a bad key fails fast.
    pub fn key(&self) -> Result<Option<audit::SigningKey>> {
        self.sign_key
            .as_deref()
            .map(audit::load_secret)
            .transpose()
            .map_err(Into::into)
    }
}

/// Refuses an output directory that already holds anything: outputs are never overwritten.
pub fn check_out_dir(out: &Path) -> Result<()> {
    audit::check_out_dir(out).map_err(with_hint)
}

/// The library's refusal, with the option that avoids it.
fn with_hint(e: audit::AuditError) -> anyhow::Error {
    match e {
        audit::AuditError::NotEmpty { .. } => anyhow::anyhow!("{e}: choose a new --out"),
        e => e.into(),
    }
}

/// The program that writes the manifest.
pub fn tool() -> audit::Tool {
    audit::Tool::current(schemas::SITECAP_VERSION, env!("SITECAP_GIT_COMMIT"))
}

/// Writes `out` whole (see [`audit::write_signed_dir`]): `fill` writes into a temporary
/// sibling directory, the manifest (signed with `key`) is added, and the directory is renamed
/// to `out`. On any error the temporary directory is removed and `out` is left as it was.
pub fn write_dir(
    out: &Path,
    kind: &str,
    key: Option<&audit::SigningKey>,
    inputs: Vec<audit::InputEntry>,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    check_out_dir(out)?;
    let manifest = audit::DirManifest {
        kind,
        key,
        tool: tool(),
        inputs,
    };
    audit::write_signed_dir(out, manifest, fill)
}

/// Make an ed25519 key pair for signing report manifests.
///
/// Writes KEY (the secret key, readable by its owner only) and KEY.pub (the public key, for
/// auditors: `sitecap verify-report DIR --pub KEY.pub`). Never overwrites.
#[derive(clap::Args)]
pub struct KeygenArgs {
    /// Path of the secret key; the public key goes to the same path with `.pub`.
    #[arg(long, value_name = "KEY")]
    out: PathBuf,
}

pub fn keygen(a: KeygenArgs) -> Result<ExitCode> {
    if let Some(dir) = a.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let pair = audit::keygen(&a.out)?;
    eprintln!(
        "secret key {} (keep it private), public key {} ({})",
        pair.secret.display(),
        pair.public.display(),
        pair.public_hex
    );
    println!("{}", pair.public.display());
    Ok(ExitCode::SUCCESS)
}

/// Check a signed metrics, compare or report directory against a public key.
///
/// Verifies the manifest's ed25519 signature, then every file: a changed byte, a missing or
/// an extra file, or an input (session, annotations, run, model) that changed since it was
/// recorded, is named, with exit code 1.
#[derive(clap::Args)]
pub struct VerifyReportArgs {
    /// The directory (holding manifest.json and manifest.sig).
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// The signer's public key (KEY.pub from `sitecap keygen`).
    #[arg(long = "pub", value_name = "KEY.pub")]
    public: PathBuf,
}

pub fn verify_report(a: VerifyReportArgs) -> Result<ExitCode> {
    let key = audit::load_public(&a.public)?;
    let v = audit::verify_dir(&a.dir, &key)?;
    println!(
        "{}: signature valid; {} files of the {} directory unchanged; {} inputs unchanged{}",
        a.dir.display(),
        v.outputs,
        v.kind,
        v.inputs_checked,
        if v.inputs_absent.is_empty() {
            String::new()
        } else {
            format!(
                "; {} inputs not at their recorded paths (not compared): {}",
                v.inputs_absent.len(),
                v.inputs_absent.join(", ")
            )
        }
    );
    Ok(ExitCode::SUCCESS)
}
