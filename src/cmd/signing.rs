//! What metrics, compare and report share: an output directory written whole or not at all,
//! with a manifest of every output and input, signed when a key is given (the `audit`
//! crate does the writing; this adds the program's identity); and the
//! `keygen` and `verify-report` commands.

use anyhow::Result;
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
    let manifest = audit::DirManifest {
        kind,
        key,
        tool: audit::Tool::current(schemas::SITECAP_VERSION, env!("SITECAP_GIT_COMMIT")),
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
    let pair = audit::keygen(&a.out)?;
    eprintln!("{}", pair.summary());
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
    println!("{}", audit::verify_dir(&a.dir, &key)?.summary(&a.dir));
    Ok(ExitCode::SUCCESS)
}
