//! `[card.comedi] ai_aref` is the card's own `motorlab_daq::Aref`: every spelling the
//! configuration accepts is the name the card reports, and nothing else parses.

use std::path::Path;

use motorlab_config::CardSetup;
use motorlab_daq::Aref;

fn pci6229_with_aref(aref: &str) -> Result<Aref, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/pci6229.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("ai_aref = \"diff\""),
        "the fixture sets ai_aref"
    );
    let text = text.replace("ai_aref = \"diff\"", &format!("ai_aref = \"{aref}\""));
    match motorlab_config::parse(&text, &path) {
        Ok(setup) => match setup.card {
            CardSetup::Comedi(c) => Ok(c.ai_aref),
            CardSetup::Sim(_) => panic!("pci6229.toml is a Comedi card"),
        },
        Err(e) => Err(e.to_string()),
    }
}

#[test]
fn every_aref_parses_from_its_name() {
    for aref in [Aref::Diff, Aref::Ground, Aref::Common, Aref::Other] {
        assert_eq!(pci6229_with_aref(aref.name()), Ok(aref));
    }
    let e = pci6229_with_aref("rse").unwrap_err();
    assert!(e.contains("ai_aref"), "{e}");
}
