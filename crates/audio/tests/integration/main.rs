//! audio's integration tests, in one binary so whisper.cpp and cpal are linked once.

mod common;
mod echo_real;
mod hearing_actor;
mod sound_card;
mod stt_real;
mod tts_actor;
mod tts_real;
