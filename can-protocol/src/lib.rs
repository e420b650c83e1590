#![no_std]
//! halfcar-hil CAN protocol (placeholder; being written).
