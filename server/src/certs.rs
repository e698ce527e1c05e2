//! The fleet's public-key infrastructure for the link's mutual TLS (`af-server fleet certs`): one CA per
//! fleet, a certificate for the server (common name [`SERVER_CERT_NAME`]) and one per robot of the roster
//! (common name: the robot id, which is what the router's access control is keyed on).
//!
//! Everything goes into one folder, named as [`TlsFiles::for_server`] and [`TlsFiles::for_robot`] expect:
//! `ca.crt`, `ca.key`, `server.crt`, `server.key`, `robot-<id>.crt`, `robot-<id>.key`. Private keys are
//! written owner-only (0600). Running it again is safe: an existing CA is reused and only missing
//! certificates are made, so a robot added to the roster gets its certificate without touching the
//! others; a CA made anew re-issues every certificate, since the old ones would not verify against it.

use std::io::Write;
use std::path::{Path, PathBuf};

use af_common::config::FleetConfig;
use af_common::link::{CA_CERT_FILE, CA_KEY_FILE, SERVER_CERT_NAME, TlsFiles};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use time::{Duration, OffsetDateTime};

/// Errors making or reading the fleet's certificates.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("certificate generation: {0}")]
    Rcgen(#[from] rcgen::Error),
    #[error("robot id {0:?} is the server's certificate name; rename the robot")]
    ReservedName(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CertError + '_ {
    move |source| CertError::Io { path: path.to_path_buf(), source }
}

/// How long a certificate is valid, relative to now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Validity {
    /// Start, in days from now (negative: in the past; a day back tolerates clocks a little behind).
    pub from_days: i64,
    /// End, in days from now.
    pub until_days: i64,
}

impl Validity {
    /// From a day ago for `days` days.
    pub fn days(days: u32) -> Validity {
        Validity { from_days: -1, until_days: i64::from(days) }
    }

    fn apply(&self, params: &mut CertificateParams) {
        let now = OffsetDateTime::now_utc();
        params.not_before = now + Duration::days(self.from_days);
        params.not_after = now + Duration::days(self.until_days);
    }
}

/// Options of [`make_fleet_certs`].
#[derive(Debug, Clone)]
pub struct CertOptions {
    /// Names (DNS names or IP addresses) the server is reached by, besides localhost, 127.0.0.1 and ::1:
    /// agents check the server's certificate against the host of their `tls/<host>:<port>` endpoint.
    pub server_names: Vec<String>,
    /// Validity of the server's and the robots' certificates.
    pub leaf: Validity,
    /// Validity of a new CA.
    pub ca: Validity,
}

impl Default for CertOptions {
    fn default() -> Self {
        CertOptions { server_names: Vec::new(), leaf: Validity::days(825), ca: Validity::days(3650) }
    }
}

/// What [`make_fleet_certs`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CertReport {
    /// Whether the CA was made now (else an existing one was reused).
    pub ca_created: bool,
    /// Certificates written now (paths of the `.crt` files).
    pub issued: Vec<PathBuf>,
    /// Certificates that were already there and kept.
    pub kept: Vec<PathBuf>,
}

/// A fleet CA able to sign certificates.
pub struct FleetCa {
    issuer: Issuer<'static, KeyPair>,
}

impl FleetCa {
    /// Loads the CA of `dir`, or makes one for fleet `fleet` when neither of its files exists. Returns
    /// whether it was made now. One file without the other is an error: reissuing the CA would silently
    /// invalidate every certificate already handed out.
    pub fn load_or_create(dir: &Path, fleet: &str, validity: Validity) -> Result<(FleetCa, bool), CertError> {
        let (cert_path, key_path) = (dir.join(CA_CERT_FILE), dir.join(CA_KEY_FILE));
        match (cert_path.exists(), key_path.exists()) {
            (true, true) => {
                let pem = std::fs::read_to_string(&cert_path).map_err(io(&cert_path))?;
                let key_pem = std::fs::read_to_string(&key_path).map_err(io(&key_path))?;
                let key = KeyPair::from_pem(&key_pem)
                    .map_err(|e| CertError::Invalid { path: key_path.clone(), reason: e.to_string() })?;
                let issuer = Issuer::from_ca_cert_pem(&pem, key)
                    .map_err(|e| CertError::Invalid { path: cert_path.clone(), reason: e.to_string() })?;
                Ok((FleetCa { issuer }, false))
            }
            (false, false) => {
                let key = KeyPair::generate()?;
                let mut params = CertificateParams::default();
                params.distinguished_name = name(&format!("AcousticFusion fleet {fleet} CA"));
                params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
                params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
                validity.apply(&mut params);
                let cert = params.self_signed(&key)?;
                write_private(&key_path, key.serialize_pem().as_bytes())?;
                write_public(&cert_path, cert.pem().as_bytes())?;
                Ok((FleetCa { issuer: Issuer::new(params, key) }, true))
            }
            (true, false) => Err(CertError::Invalid {
                path: key_path,
                reason: format!("missing, but {} exists; restore it or remove both", cert_path.display()),
            }),
            (false, true) => Err(CertError::Invalid {
                path: cert_path,
                reason: format!("missing, but {} exists; restore it or remove both", key_path.display()),
            }),
        }
    }

    /// Signs a new certificate with common name `common_name` and writes it and its new key to the
    /// files of `files`. `names` become subject alternative names (a server's); `server` adds the
    /// server-authentication usage (robots only ever authenticate as clients).
    pub fn issue(
        &self,
        files: &TlsFiles,
        common_name: &str,
        names: &[String],
        server: bool,
        validity: Validity,
    ) -> Result<(), CertError> {
        let (Some(cert_path), Some(key_path)) = (&files.certificate, &files.private_key) else {
            return Err(CertError::Invalid { path: PathBuf::new(), reason: "no certificate or key path".into() });
        };
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(names.to_vec())?;
        params.distinguished_name = name(common_name);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
        if server {
            params.extended_key_usages.push(ExtendedKeyUsagePurpose::ServerAuth);
        }
        validity.apply(&mut params);
        let cert = params.signed_by(&key, &self.issuer)?;
        write_private(key_path, key.serialize_pem().as_bytes())?;
        write_public(cert_path, cert.pem().as_bytes())?;
        Ok(())
    }
}

fn name(common_name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, "AcousticFusion");
    dn.push(DnType::CommonName, common_name);
    dn
}

/// The names in the server's certificate: loopback plus `extra`, without repeats.
pub fn server_names(extra: &[String]) -> Vec<String> {
    let mut names: Vec<String> = ["localhost", "127.0.0.1", "::1"].iter().map(|s| s.to_string()).collect();
    for n in extra {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    names
}

/// Makes what is missing of the fleet's certificates in `dir` (created if needed, owner-only): the CA,
/// the server's certificate and one per robot of `fleet`.
pub fn make_fleet_certs(fleet: &FleetConfig, dir: &Path, options: &CertOptions) -> Result<CertReport, CertError> {
    if let Some(r) = fleet.robots.iter().find(|r| r.id == SERVER_CERT_NAME) {
        return Err(CertError::ReservedName(r.id.clone()));
    }
    create_private_dir(dir)?;
    let (ca, ca_created) = FleetCa::load_or_create(dir, &fleet.name, options.ca)?;
    let mut report = CertReport { ca_created, ..Default::default() };
    let mut leaves =
        vec![(TlsFiles::for_server(dir), SERVER_CERT_NAME.to_string(), server_names(&options.server_names), true)];
    for r in &fleet.robots {
        leaves.push((TlsFiles::for_robot(dir, &r.id), r.id.clone(), Vec::new(), false));
    }
    for (files, cn, names, server) in leaves {
        let (Some(cert), Some(key)) = (&files.certificate, &files.private_key) else { continue };
        if !ca_created && cert.exists() && key.exists() {
            report.kept.push(cert.clone());
            continue;
        }
        ca.issue(&files, &cn, &names, server, options.leaf)?;
        report.issued.push(cert.clone());
    }
    Ok(report)
}

fn create_private_dir(dir: &Path) -> Result<(), CertError> {
    if dir.is_dir() {
        return Ok(());
    }
    let mut b = std::fs::DirBuilder::new();
    b.recursive(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::DirBuilderExt;
        b.mode(0o700);
    }
    b.create(dir).map_err(io(dir))
}

/// Writes through a temporary file and a rename, so a crash never leaves half a key or certificate
/// under the real name (which a rerun would then keep).
fn write_file(path: &Path, bytes: &[u8], mode: u32) -> Result<(), CertError> {
    let tmp = path.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    let mut f = options.open(&tmp).map_err(io(&tmp))?;
    f.write_all(bytes).and_then(|_| f.sync_all()).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

fn write_private(path: &Path, bytes: &[u8]) -> Result<(), CertError> {
    write_file(path, bytes, 0o600)
}

fn write_public(path: &Path, bytes: &[u8]) -> Result<(), CertError> {
    write_file(path, bytes, 0o644)
}

#[cfg(test)]
mod tests {
    use super::*;
    use af_common::config::{FleetRobot, Footprint};

    fn fleet(ids: &[&str]) -> FleetConfig {
        FleetConfig {
            name: "t".into(),
            known_starts: false,
            robots: ids
                .iter()
                .map(|id| FleetRobot {
                    id: id.to_string(),
                    kind: "test".into(),
                    footprint: Footprint { size: [0.5, 0.5, 0.5], center: None },
                    folder: None,
                    start: None,
                })
                .collect(),
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("af-certs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn certificates_are_made_once_and_missing_ones_added() {
        let dir = scratch("idem");
        let r = make_fleet_certs(&fleet(&["a", "b"]), &dir, &CertOptions::default()).unwrap();
        assert!(r.ca_created);
        assert_eq!(r.issued.len(), 3);
        let ca = std::fs::read(dir.join(CA_CERT_FILE)).unwrap();
        let a = std::fs::read(dir.join("robot-a.crt")).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            for key in ["ca.key", "server.key", "robot-a.key", "robot-b.key"] {
                let mode = std::fs::metadata(dir.join(key)).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{key}");
            }
        }
        // Again with one more robot: the CA and the existing certificates stay, the new robot's is added.
        let r = make_fleet_certs(&fleet(&["a", "b", "c"]), &dir, &CertOptions::default()).unwrap();
        assert!(!r.ca_created);
        assert_eq!(r.issued, vec![dir.join("robot-c.crt")]);
        assert_eq!(r.kept.len(), 3);
        assert_eq!(std::fs::read(dir.join(CA_CERT_FILE)).unwrap(), ca);
        assert_eq!(std::fs::read(dir.join("robot-a.crt")).unwrap(), a);
        // A CA without its key is refused rather than replaced.
        std::fs::remove_file(dir.join(CA_KEY_FILE)).unwrap();
        assert!(make_fleet_certs(&fleet(&["a"]), &dir, &CertOptions::default()).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_robot_cannot_take_the_server_name() {
        let dir = scratch("reserved");
        let e = make_fleet_certs(&fleet(&["a", SERVER_CERT_NAME]), &dir, &CertOptions::default()).unwrap_err();
        assert!(matches!(e, CertError::ReservedName(_)), "{e}");
        assert!(!dir.exists());
    }
}
