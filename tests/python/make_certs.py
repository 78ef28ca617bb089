"""Certificates for the TLS link tests (PEM, EC P-256, with the `cryptography` package):

- ca.pem / ca.key: the graph's CA;
- node.pem / node.key: signed by it, valid now, naming every address given (IP SANs) and
  `localhost`;
- expired.pem / expired.key: signed by the same CA, names the same, expired yesterday;
- other-ca.pem, stranger.pem / stranger.key: another CA, and a certificate it signed that
  names the same addresses (a peer from elsewhere).

usage: make_certs.py OUT_DIR ADDRESS [ADDRESS ...]
"""

import datetime
import ipaddress
import os
import sys

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

NOW = datetime.datetime.now(datetime.timezone.utc)
DAY = datetime.timedelta(days=1)


def key():
    return ec.generate_private_key(ec.SECP256R1())


def name(cn):
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def write(out, stem, cert, k=None):
    with open(os.path.join(out, f"{stem}.pem"), "wb") as f:
        f.write(cert.public_bytes(serialization.Encoding.PEM))
    if k is not None:
        with open(os.path.join(out, f"{stem}.key"), "wb") as f:
            f.write(k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption()))


def ca(cn):
    k = key()
    cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(name(cn))
            .public_key(k.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(NOW - DAY).not_valid_after(NOW + 30 * DAY)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .sign(k, hashes.SHA256()))
    return cert, k


def leaf(issuer, issuer_key, addresses, before, after):
    k = key()
    sans = [x509.DNSName("localhost")] + [x509.IPAddress(ipaddress.ip_address(a)) for a in addresses]
    cert = (x509.CertificateBuilder().subject_name(name("stablehand node")).issuer_name(issuer.subject)
            .public_key(k.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(before).not_valid_after(after)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                  x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .sign(issuer_key, hashes.SHA256()))
    return cert, k


def main():
    out, addresses = sys.argv[1], sys.argv[2:]
    os.makedirs(out, exist_ok=True)
    root, root_key = ca("stablehand test CA")
    write(out, "ca", root, root_key)
    write(out, "node", *leaf(root, root_key, addresses, NOW - DAY, NOW + 30 * DAY))
    write(out, "expired", *leaf(root, root_key, addresses, NOW - 30 * DAY, NOW - DAY))
    other, other_key = ca("another CA")
    write(out, "other-ca", other)
    write(out, "stranger", *leaf(other, other_key, addresses, NOW - DAY, NOW + 30 * DAY))


if __name__ == "__main__":
    main()
