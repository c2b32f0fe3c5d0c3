//! The console's forms, read strictly: each field once, no field the form does not have, every
//! value checked, and an error that names the field and what was expected. Pure.

use botronka_bus::Trust;
use botronka_bus::people::PersonName;

/// Why a form was refused (a 400, with this text).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("field {field:?}: {problem}")]
pub struct FormError {
    /// The form field refused, as named in the form.
    pub field: String,
    /// What is wrong with it and what was expected, for the person at the browser.
    pub problem: String,
}

fn refused(field: &str, problem: impl Into<String>) -> FormError {
    FormError { field: field.to_owned(), problem: problem.into() }
}

/// A form's fields, each given once.
#[derive(Debug)]
pub struct Form {
    fields: Vec<(String, String)>,
}

impl Form {
    /// Reads `application/x-www-form-urlencoded` bytes whose fields are among `allowed`.
    pub fn parse(body: &[u8], allowed: &[&str]) -> Result<Form, FormError> {
        let mut fields: Vec<(String, String)> = Vec::new();
        for (name, value) in form_urlencoded::parse(body) {
            if !allowed.contains(&name.as_ref()) {
                return Err(refused(&name, format!("not a field of this form: expected {}", allowed.join(", "))));
            }
            if fields.iter().any(|(seen, _)| *seen == name) {
                return Err(refused(&name, "given twice: expected it once"));
            }
            fields.push((name.into_owned(), value.into_owned()));
        }
        Ok(Form { fields })
    }

    /// The field's text, which must be there.
    pub fn text(&self, field: &str) -> Result<&str, FormError> {
        self.fields
            .iter()
            .find(|(name, _)| name == field)
            .map(|(_, value)| value.as_str())
            .ok_or_else(|| refused(field, "missing"))
    }

    /// The field's text, if the form has it.
    pub fn optional(&self, field: &str) -> Option<&str> {
        self.fields.iter().find(|(name, _)| name == field).map(|(_, value)| value.as_str())
    }

    /// The field as a person's name, checked as [`PersonName::parse`] checks it.
    pub fn name(&self, field: &str) -> Result<PersonName, FormError> {
        PersonName::parse(self.text(field)?).map_err(|bad| refused(field, bad.to_string()))
    }

    /// A trust level; `allowed` lists the ones this form takes.
    pub fn trust(&self, field: &str, allowed: &[Trust]) -> Result<Trust, FormError> {
        let text = self.text(field)?;
        text.parse::<Trust>().ok().filter(|trust| allowed.contains(trust)).ok_or_else(|| {
            let names: Vec<String> = allowed.iter().map(ToString::to_string).collect();
            refused(field, format!("{text:?} is not a trust level here: expected one of {}", names.join(", ")))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const FIELDS: &[&str] = &["csrf", "name", "trust"];

    #[test]
    fn a_well_formed_form_gives_its_fields_checked() {
        let form = Form::parse(b"csrf=abc&name=anne-marie+o%27neill&trust=FRIEND", FIELDS).unwrap();
        assert_eq!(form.text("csrf"), Ok("abc"));
        assert_eq!(form.name("name").unwrap().as_str(), "Anne-Marie O'Neill");
        assert_eq!(form.trust("trust", &[Trust::Guest, Trust::Friend]), Ok(Trust::Friend));
    }

    #[test]
    fn every_refusal_names_its_field_and_what_was_expected() {
        let cases: [(&[u8], &str, &str); 5] = [
            (b"csrf=a&csrf=b", "csrf", "given twice: expected it once"),
            (b"role=admin", "role", "not a field of this form: expected csrf, name, trust"),
            (b"name=r2d2", "name", "\"r2d2\" is not a name: expected letters only"),
            (b"name=bob&trust=KING", "trust", "\"KING\" is not a trust level here: expected one of GUEST, FRIEND"),
            (b"", "name", "missing"),
        ];
        for (body, field, problem) in cases {
            let error = Form::parse(body, FIELDS).and_then(|form| {
                form.name("name")?;
                form.trust("trust", &[Trust::Guest, Trust::Friend]).map(drop)
            });
            let error = error.expect_err("refused");
            assert_eq!(error.field, field);
            assert!(error.problem.starts_with(problem), "{error}");
        }
    }

    proptest! {
        #[test]
        fn any_body_is_read_or_refused_without_panicking(body in proptest::collection::vec(any::<u8>(), 0..200)) {
            if let Ok(form) = Form::parse(&body, FIELDS) {
                let _ = (form.name("name"), form.trust("trust", &Trust::ALL), form.text("csrf"));
            }
        }
    }
}
