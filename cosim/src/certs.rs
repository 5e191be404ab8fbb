//! `cosim certs`: a certificate authority and one certificate per node, for mutual TLS.
//!
//! Each node presents `<name>.pem` (common name = the node's name, which is what zenoh's access
//! control matches, see `config/`) signed by `ca.pem`; every node trusts `ca.pem` only. The
//! certificates name `localhost`, `127.0.0.1` and every `--san` (the addresses or host names
//! others connect to: TLS checks the address dialled against them). A folder that already has
//! a CA (`ca.pem` + `ca.key`) keeps it and only adds node certificates.

use anyhow::{bail, Context, Result};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

/// What `cosim certs` writes: paths of the CA certificate and of each node's certificate.
#[derive(Debug)]
pub struct Issued {
    pub ca: PathBuf,
    pub created_ca: bool,
    pub nodes: Vec<PathBuf>,
}

fn write_private(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("write {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("restrict {}", path.display()))?;
    }
    Ok(())
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Issue certificates for `names` into `dir`, under the CA there (made if missing, with
/// common name `ca_name`); `sans`: extra subject alternative names for every certificate.
pub fn issue(dir: &Path, names: &[String], sans: &[String], ca_name: &str) -> Result<Issued> {
    if names.is_empty() {
        bail!("no node names: give e.g. --nodes plant,observer,controller,recorder,trace");
    }
    for n in names {
        if !valid_name(n) {
            bail!("node name `{n}`: use letters, digits, - and _ (it becomes the file name and the certificate's common name)");
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let ca_pem = dir.join("ca.pem");
    let ca_key_path = dir.join("ca.key");
    let (ca_cert, ca_key, created_ca) = if ca_pem.exists() || ca_key_path.exists() {
        let key_text = std::fs::read_to_string(&ca_key_path).with_context(|| {
            format!(
                "{} exists but its key {} cannot be read: remove both to make a new CA",
                ca_pem.display(),
                ca_key_path.display()
            )
        })?;
        let cert_text = std::fs::read_to_string(&ca_pem)
            .with_context(|| format!("read {}", ca_pem.display()))?;
        let key = KeyPair::from_pem(&key_text)
            .with_context(|| format!("{}: not a private key", ca_key_path.display()))?;
        let params = CertificateParams::from_ca_cert_pem(&cert_text)
            .with_context(|| format!("{}: not a CA certificate", ca_pem.display()))?;
        // Re-signing with the same key and parameters gives a certificate with the same
        // subject and key: what the node certificates' issuer and signature refer to.
        let cert = params
            .self_signed(&key)
            .context("rebuild the CA certificate")?;
        (cert, key, false)
    } else {
        let key = KeyPair::generate().context("generate the CA key")?;
        let mut params = CertificateParams::new(Vec::<String>::new())?;
        params.distinguished_name.push(DnType::CommonName, ca_name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let cert = params
            .self_signed(&key)
            .context("sign the CA certificate")?;
        std::fs::write(&ca_pem, cert.pem())
            .with_context(|| format!("write {}", ca_pem.display()))?;
        write_private(&ca_key_path, &key.serialize_pem())?;
        (cert, key, true)
    };
    let mut alt: Vec<String> = vec!["localhost".into(), "127.0.0.1".into()];
    for s in sans {
        if !alt.contains(s) {
            alt.push(s.clone());
        }
    }
    let mut nodes = Vec::new();
    for name in names {
        let key = KeyPair::generate().with_context(|| format!("generate the key of {name}"))?;
        let mut params = CertificateParams::new(alt.clone())
            .with_context(|| format!("subject alternative names {alt:?}"))?;
        params
            .distinguished_name
            .push(DnType::CommonName, name.as_str());
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        let cert = params
            .signed_by(&key, &ca_cert, &ca_key)
            .with_context(|| format!("sign the certificate of {name}"))?;
        let pem = dir.join(format!("{name}.pem"));
        std::fs::write(&pem, cert.pem()).with_context(|| format!("write {}", pem.display()))?;
        write_private(&dir.join(format!("{name}.key")), &key.serialize_pem())?;
        nodes.push(pem);
    }
    Ok(Issued {
        ca: ca_pem,
        created_ca,
        nodes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cosim-certs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn issues_a_ca_and_node_certificates_and_keeps_the_ca() {
        let dir = scratch("keep");
        let first = issue(&dir, &["plant".into()], &["10.77.0.1".into()], "test CA").unwrap();
        assert!(first.created_ca);
        let ca = std::fs::read_to_string(&first.ca).unwrap();
        assert!(ca.starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(std::fs::read_to_string(dir.join("plant.key"))
            .unwrap()
            .contains("PRIVATE KEY"));
        let second = issue(&dir, &["intruder".into()], &[], "ignored").unwrap();
        assert!(!second.created_ca);
        assert_eq!(std::fs::read_to_string(&second.ca).unwrap(), ca, "CA kept");
        assert!(dir.join("intruder.pem").is_file());
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.join("ca.key"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_names_are_refused() {
        let dir = scratch("bad");
        let e = issue(&dir, &["../x".into()], &[], "CA")
            .unwrap_err()
            .to_string();
        assert!(e.contains("node name `../x`"), "{e}");
        let e = issue(&dir, &[], &[], "CA").unwrap_err().to_string();
        assert!(e.contains("no node names"), "{e}");
    }
}
