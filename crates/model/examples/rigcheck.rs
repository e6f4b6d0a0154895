//! Print the validation result of rig files given on the command line.
fn main() {
    for a in std::env::args().skip(1) {
        match rig_model::RigFile::from_path(&a) {
            Ok(r) => println!("{a}: ok ({})", r.rig.name),
            Err(e) => println!("{e}"),
        }
    }
}
